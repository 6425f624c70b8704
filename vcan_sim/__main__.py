"""`python -m vcan_sim`: the `vcan-sim` command line."""

from vcan_sim.cli import main

raise SystemExit(main())
