#!/usr/bin/env python3
"""Print live messages of a topic as YAML, exactly like `ros2 topic echo` (which does not install from PyPI).

    python scripts/topic_echo.py /gnc/estimate --once
    python scripts/topic_echo.py /truth/relative --field pose.pose.position --count 5 --domain-id 7
    python scripts/topic_echo.py /sensors/shear geometry_msgs/msg/PoseWithCovarianceStamped

The type is discovered from the graph unless given; arrays longer than 128 are cut like the CLI
does unless --full-length. Exit 0 after --once/--count or Ctrl-C, 1 for an unknown topic/field/type.
"""
import sys

import _bootstrap

_bootstrap.ensure_venv()

from starshade_sim.live.echo import echo_main

sys.exit(echo_main(sys.argv[1:]))
