"""`python -m flightrl.cli`: the `flightrl` command."""

import sys

from flightrl.cli import main

sys.exit(main())
