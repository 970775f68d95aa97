#!/usr/bin/env python3
"""Print the parameter reference of every node as Markdown (docs/parameters.md is its output)."""
import sys

import _bootstrap

_bootstrap.ensure_venv()

from starshade_sim.run.paramdoc import markdown

sys.stdout.write(markdown())
