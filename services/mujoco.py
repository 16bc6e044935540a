"""Entry point of the MuJoCo simulated bridge service (same as ``wamqp mujoco``)."""

import sys

from wamqp.service.mujoco_bridge import main

if __name__ == "__main__":
    sys.exit(main())
