#!/usr/bin/env python3
"""Run the test suite (sets up .venv on first use). Extra arguments go to pytest, e.g. `-m "not slow"`."""
import sys

import _bootstrap

if __name__ == '__main__':
    # The guard matters: Dask's workers start with multiprocessing's spawn method, which imports
    # the main module again in every worker.
    _bootstrap.ensure_venv()

    import pytest

    sys.exit(pytest.main(['-q', '-rfE', str(_bootstrap.ROOT / 'tests'), *sys.argv[1:]]))
