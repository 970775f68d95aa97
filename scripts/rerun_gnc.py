#!/usr/bin/env python3
"""Re-run the estimator (and the controller's decisions) over a bag's recorded measurements and
compare with the recorded estimates and commands — to test a filter change against a past run.

    python scripts/rerun_gnc.py RUN_DIR/bag [--out DIR] [--params FILE] [--from-start]

Parameters default to RUN_DIR/params.yaml (the run's resolved parameters). Exit 0 when compared,
1 when the bag is unreadable or has no estimates, 2 when the --params file is unreadable or
holds an invalid value (one line on stderr).
"""
import sys

import _bootstrap

_bootstrap.ensure_venv()

from starshade_sim.bag.offline import main

sys.exit(main(sys.argv[1:]))
