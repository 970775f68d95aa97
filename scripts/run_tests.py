#!/usr/bin/env python3
"""Run the test suite (sets up .venv on first use). Extra arguments go to pytest, e.g. `-m "not slow"`."""
import sys

import _bootstrap

_bootstrap.ensure_venv()

import pytest  # noqa: E402  (only importable inside the venv)

sys.exit(pytest.main(['-q', '-rfE', str(_bootstrap.ROOT / 'tests'), *sys.argv[1:]]))
