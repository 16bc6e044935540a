"""Entry point of the quasi-static simulated bridge service (same as ``wamqp sim``)."""

import sys

from wamqp.service.sim_bridge import main

if __name__ == "__main__":
    sys.exit(main())
