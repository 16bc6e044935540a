"""Is a spatial planner scene a detour? (:mod:`wamqp.planner.detours`)."""

import sys

from wamqp.planner.detours import main

if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
