#!/usr/bin/env python3
"""Run the starshade formation-keeping graph (sets up .venv on first use). See --help."""
import signal
import sys

# SIGINT and SIGTERM stay blocked (pending, not lost) through the interpreter re-execs and the
# imports, until main() has installed its handlers: an interrupt at any instant from here on then
# ends the run cleanly, never as an exception in the middle of an import.
signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})

import _bootstrap

_bootstrap.ensure_venv(hold_signals=True)

from starshade_sim.run.orchestrator import main

sys.exit(main())
