"""Closed-loop RRT over seeds per scene (same as ``wamqp bench plan``)."""

import sys

from wamqp.benchmarks.plan import main

if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
