#!/usr/bin/env python3
"""Run the checks (sets up .venv on first use): `ruff check`, then `mypy`, then pytest.

Extra arguments go to pytest, e.g. `-m "not slow"` or a test path. A lint or type failure stops
before pytest with a non-zero exit code.
"""
import subprocess
import sys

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

    sys.exit(pytest.main(['-q', '-rfE', str(_bootstrap.ROOT / 'tests'), *sys.argv[1:]]))
