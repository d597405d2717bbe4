"""``python -m flighttrain.cli``."""

import sys

from . import main

sys.exit(main())
