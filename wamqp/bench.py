"""``wamqp bench <name>``: dispatch to the benchmark modules in :mod:`wamqp.benchmarks`.

The scripts in ``tools/`` call the same modules, so a benchmark is reachable both as
``python tools/bench_<name>.py`` and as ``wamqp bench <name>``.
"""

from __future__ import annotations

import importlib
import sys

BENCHMARKS: dict[str, str] = {
    "tick": "wamqp.benchmarks.tick",
    "latency": "wamqp.benchmarks.latency",
    "plan": "wamqp.benchmarks.plan",
    "soak": "wamqp.benchmarks.soak",
    "plant": "wamqp.benchmarks.plant",
    "statics": "wamqp.benchmarks.statics",
    "echo": "wamqp.benchmarks.echo",
}


def main(argv: list[str]) -> int:
    if not argv or argv[0] not in BENCHMARKS:
        print(f"usage: wamqp bench {{{'|'.join(BENCHMARKS)}}} [options]", file=sys.stderr)
        return 2
    module = importlib.import_module(BENCHMARKS[argv[0]])
    return int(module.main(argv[1:]) or 0)
