#!/usr/bin/env python3
"""Run the starshade formation-keeping graph (sets up .venv on first use). See --help."""
import signal
import sys


def _interrupted_before_start(signum, frame):
    # Until main() installs its own handlers (and again after it restores them) an interrupt
    # has nothing to stop: one line and the documented exit code, no traceback.
    print(f'interrupted by {signal.Signals(signum).name} before the run started: nothing was started',
          file=sys.stderr)
    raise SystemExit(128 + signum)


for _sig in (signal.SIGINT, signal.SIGTERM):
    signal.signal(_sig, _interrupted_before_start)
# _bootstrap (and the ROS wheels' start-up) re-exec the interpreter with these signals blocked, so
# one that arrives in between stays pending until this handler is in place.
signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT, signal.SIGTERM})

import _bootstrap

_bootstrap.ensure_venv(hold_signals=True)

from starshade_sim.run.orchestrator import main

sys.exit(main())
