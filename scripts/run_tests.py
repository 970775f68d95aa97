#!/usr/bin/env python3
"""Run the checks (sets up .venv on first use): `ruff check`, then `mypy`, then pytest.

Extra arguments go to pytest, e.g. `-m "not slow"`, or test paths (which then replace `tests/`).
A lint or type failure stops before pytest with a non-zero exit code.
"""
import subprocess
import sys
from pathlib import Path

import _bootstrap


def _check(name: str, argv: list[str]) -> bool:
    print(f'[checks] {name}', file=sys.stderr, flush=True)
    return subprocess.run([sys.executable, '-m', *argv], cwd=_bootstrap.ROOT).returncode == 0


if __name__ == '__main__':
    # The guard matters: Dask's workers start with multiprocessing's spawn method, which imports
    # the main module again in every worker.
    _bootstrap.ensure_venv()

    if not _check('ruff check', ['ruff', 'check', '--quiet']):
        sys.exit(1)
    if not _check('mypy', ['mypy']):
        sys.exit(1)

    import pytest

    # A test path among the arguments narrows the run to it; without one, every test runs.
    extra = sys.argv[1:]
    narrowed = any(not a.startswith('-') and Path(a.split('::')[0]).exists() for a in extra)
    sys.exit(pytest.main(['-q', '-rfE', *([] if narrowed else [str(_bootstrap.ROOT / 'tests')]), *extra]))
