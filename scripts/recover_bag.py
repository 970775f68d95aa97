#!/usr/bin/env python3
"""Recover a bag whose recorder was killed (SIGKILL leaves an mcap without footer or metadata.yaml).

    python scripts/recover_bag.py RUN_DIR/bag [RUN_DIR/bag_recovered]     (default: BAG_recovered)

Reads everything up to the last complete record (all but the last buffered chunk) and writes it
as a proper rosbag2 mcap bag that rosbags, `ros2 bag info` and Foxglove open normally.
Exit 0 when written, 1 when nothing is readable (one line on stderr).
"""
import sys

import _bootstrap

_bootstrap.ensure_venv()

from starshade_sim.bag.reader import main

sys.exit(main(sys.argv[1:]))
