#!/usr/bin/env python3
"""Analyse a formation run's bag: metrics, verdicts and plots, without a ROS install.

    python scripts/analyze_bag.py RUN_DIR/bag --out RUN_DIR/analysis
        [--distance M] [--targeting-radius M] [--no-plots]

Writes OUT/report.json, OUT/report.md and the PNG figures. Reads intact rosbag2 bags (mcap or
sqlite3) and recovers what it can from damaged ones (warning on stderr). Exit 0 when analysed,
1 when the bag is unreadable or has no truth, 2 for a bad flag (one line on stderr, no traceback,
nothing written).
"""
import sys

import _bootstrap

_bootstrap.ensure_venv()

from starshade_sim.bag.analysis import main

sys.exit(main(sys.argv[1:]))
