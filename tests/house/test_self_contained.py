"""The repository explains itself: no file points outside it.

Every tracked text file is searched for references to places that are not in the repository:
absolute paths of the machine it was written on, relative paths that climb out of the checkout,
the design notes that lived outside it, and repository paths (`docs/…`, `src/…`, …) or Markdown
links that name a file that does not exist.
"""
from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
TOP_DIRS = ('docs', 'src', 'scripts', 'tests', 'docker')

# Documents that were never part of the repository; cite docs/design.md or the seeds by title.
FOREIGN_NAMES = re.compile(r'\b(DESIGN|PLATFORM)\.md\b|shared/seeds|\.\./shared')
# Absolute paths of a particular machine (/tmp in an example command and /opt/ros of the docker
# image are fine).
MACHINE_PATHS = re.compile(r'(?<![\w.])/(work|home|Users)/[\w.-]+')
# A path into the repository: docs/x.md, src/pkg/mod.py, scripts/x.py, tests/…, docker/…
_TOP = '|'.join(TOP_DIRS)
REPO_PATH = re.compile(rf'(?<![\w./-])((?:{_TOP})/[\w./-]*[\w-]\.(?:md|py|yaml|yml|toml|xml|sh|json|txt))')
MD_LINK = re.compile(r'\]\(([^)\s#]+)(?:#[^)]*)?\)')


def tracked_text_files() -> list[Path]:
    # Tracked files and new ones not yet committed (not the ignored: .venv, runs, caches).
    names = subprocess.run(['git', 'ls-files', '--cached', '--others', '--exclude-standard'], cwd=ROOT,
                           capture_output=True, text=True, check=True).stdout.split()
    out = []
    for name in names:
        path = ROOT / name
        if not path.is_file() or path.stat().st_size > 2_000_000:
            continue
        try:
            path.read_text(encoding='utf-8')
        except UnicodeDecodeError:
            continue
        out.append(path)
    return out


FILES = tracked_text_files()
THIS = Path(__file__).resolve()


def _problems(path: Path) -> list[str]:
    text = path.read_text(encoding='utf-8')
    rel = path.relative_to(ROOT)
    found = []
    for n, line in enumerate(text.splitlines(), 1):
        where = f'{rel}:{n}'
        if m := FOREIGN_NAMES.search(line):
            found.append(f'{where}: names {m.group(0)!r}, which is not in the repository')
        if m := MACHINE_PATHS.search(line):
            found.append(f'{where}: absolute machine path {m.group(0)!r}')
        for m in REPO_PATH.finditer(line):
            target = m.group(1).rstrip('.')
            if '*' in target or '<' in target:
                continue
            if not (ROOT / target).exists() and not (path.parent / target).exists():
                found.append(f'{where}: {target} does not exist')
        if path.suffix == '.md':
            for m in MD_LINK.finditer(line):
                target = m.group(1)
                if re.match(r'[a-z]+:', target):
                    continue
                resolved = (path.parent / target).resolve()
                if ROOT not in (resolved, *resolved.parents):
                    found.append(f'{where}: link {target} leaves the repository')
                elif not resolved.exists():
                    found.append(f'{where}: link {target} does not exist')
    return found


def test_the_files_are_found():
    assert len(FILES) > 100
    assert ROOT / 'README.md' in FILES and ROOT / 'docs' / 'design.md' in FILES


@pytest.mark.parametrize('path', [f for f in FILES if f != THIS], ids=lambda p: str(p.relative_to(ROOT)))
def test_no_reference_outside_the_repository(path):
    assert _problems(path) == []


def test_the_checks_catch_what_they_should(tmp_path):
    bad = ROOT / 'docs' / '_probe_self_contained.md'
    bad.write_text('See DESIGN.md, /work/shared/x, docs/nowhere.md and [a](../../outside.md).\n')
    try:
        problems = _problems(bad)
    finally:
        bad.unlink()
    assert len(problems) == 4, problems
