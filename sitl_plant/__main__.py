"""``python -m sitl_plant`` = the ``sitl-plant`` command."""

import sys

from sitl_plant.cli import main

sys.exit(main())
