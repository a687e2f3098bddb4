"""``python -m cosim.vehicle``: the vehicle's command line (:mod:`cosim.vehicle.cli`)."""

import sys

from cosim.vehicle.cli import main
from memcosim.cli import run_cli

sys.exit(run_cli(main))
