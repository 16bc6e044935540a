"""Entry point of the controller daemon service (same as ``wamqp daemon``)."""

import sys

from wamqp.service.daemon_main import main

if __name__ == "__main__":
    sys.exit(main())
