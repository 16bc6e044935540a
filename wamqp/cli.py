"""The ``wamqp`` console script: one subcommand per entry point.

Each subcommand lives in the module that owns it and exposes ``main(argv) -> int``;
this file only dispatches, so the CLI stays thin over the package.
"""

from __future__ import annotations

import importlib
import sys

#: subcommand → (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "daemon": ("wamqp.service.daemon_main", "run the controller daemon"),
    "sim": ("wamqp.service.sim_bridge", "run the quasi-static simulated bridge"),
    "mujoco": ("wamqp.service.mujoco_bridge", "run the MuJoCo simulated bridge"),
    "goal": ("wamqp.service.client", "send a goal (optionally wait for it)"),
    "cancel": ("wamqp.service.client", "cancel the running goal"),
    "status": ("wamqp.service.client", "print the daemon status"),
    "demo": ("wamqp.demo", "daemon + simulated bridge on loopback, one goal, a plot"),
    "run": ("wamqp.offline", "offline closed-loop run on the quasi-static model"),
    "bench": ("wamqp.bench", "benchmarks: tick, latency, plan, soak"),
    "plan": ("wamqp.planner.cli", "plan a route around obstacles and plot it"),
    "grasp": ("wamqp.grasp_cli", "find a balanced initial grasp and write it into a scene"),
    "certs": ("wamqp.service.certs", "make a throwaway CA and certificates for mTLS"),
}

#: optional top-level module → the pyproject.toml extra that installs it
EXTRAS: dict[str, str] = {"mujoco": "mujoco", "ompl": "ompl"}


def _usage() -> str:
    lines = ["usage: wamqp <command> [options]", "", "commands:"]
    lines += [f"  {name:<8} {text}" for name, (_, text) in COMMANDS.items()]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(_usage())
        return 0
    name, rest = argv[0], argv[1:]
    if name not in COMMANDS:
        print(f"wamqp: unknown command {name!r}\n\n{_usage()}", file=sys.stderr)
        return 2
    try:
        module = importlib.import_module(COMMANDS[name][0])
        # Modules that serve several subcommands (goal/cancel/status) take the name first.
        if getattr(module, "MULTI_COMMAND", False):
            return int(module.main([name, *rest]) or 0)
        return int(module.main(rest) or 0)
    except ModuleNotFoundError as err:
        extra = EXTRAS.get((err.name or "").partition(".")[0])
        if extra is None:
            raise
        print(f"wamqp {name}: needs {err.name}, from the {extra!r} extra: "
              f"pip install 'wamqp[{extra}]'", file=sys.stderr)
        return 2

if __name__ == "__main__":
    sys.exit(main())
