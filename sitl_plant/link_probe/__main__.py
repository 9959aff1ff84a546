"""``python -m sitl_plant.link_probe``: the command line (``cli.py``)."""

import sys

from sitl_plant.link_probe.cli import main

if __name__ == "__main__":
    sys.exit(main())
