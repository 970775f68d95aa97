#!/usr/bin/env python3
"""Run the starshade formation-keeping graph (sets up .venv on first use). See --help."""
import sys

import _bootstrap

_bootstrap.ensure_venv()

from starshade_sim.run.orchestrator import main

sys.exit(main())
