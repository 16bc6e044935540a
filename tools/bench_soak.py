"""Soak: daemon + real-time bridge with goal churn (same as ``wamqp bench soak``)."""

import sys

from wamqp.benchmarks.soak import main

if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
