"""Shared test helpers (tests/helpers) on the import path of every test directory."""
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent / 'helpers'))
