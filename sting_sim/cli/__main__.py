"""`python -m sting_sim.cli ARGS` runs the `sting-sim` command."""

import sys

from sting_sim.cli import main

sys.exit(main())
