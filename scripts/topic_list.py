#!/usr/bin/env python3
"""List the topics of a ROS 2 graph, like `ros2 topic list` (-t types, -c count, -v publisher and
subscriber counts), for machines without the ros2 CLI.

    python scripts/topic_list.py -t --domain-id 7
"""
import sys

import _bootstrap

_bootstrap.ensure_venv()

from starshade_sim.live.echo import list_main

sys.exit(list_main(sys.argv[1:]))
