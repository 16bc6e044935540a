"""The 3-D quasi-static plant's Newton solve, old and new (same as ``wamqp bench statics``)."""

import sys

from wamqp.benchmarks.statics import main

if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
