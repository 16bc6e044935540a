"""State → command latency over Zenoh (same as ``wamqp bench latency``)."""

import sys

from wamqp.benchmarks.latency import main

if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
