"""Run the experiments and regenerate docs/results.md and docs/figures (``make experiments``).

    python tools/experiments.py [--quick] [--out docs/figures] [--results docs/results.md]
"""

import sys

from wamqp.experiments.suite import main

if __name__ == "__main__":
    sys.exit(main())
