#!/usr/bin/env python3
"""Publish a recorded bag back onto DDS with its original types and a /clock, like `ros2 bag play`.

    python scripts/replay_bag.py RUN_DIR/bag --rate 10 --domain-id 7
    python scripts/replay_bag.py RUN_DIR/bag --topics /truth/relative /gnc/estimate --loop

--rate 0 publishes as fast as possible; --wait-subscribers N waits for N matched subscriptions first.
Exit 0 when done or interrupted, 1 when the bag is unreadable.
"""
import sys

import _bootstrap

_bootstrap.ensure_venv()

from starshade_sim.live.replay import main

sys.exit(main(sys.argv[1:]))
