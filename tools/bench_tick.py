"""Controller tick time against the Pinocchio + ProxSuite floor (same as ``wamqp bench tick``)."""

import sys

from wamqp.benchmarks.tick import main

if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
