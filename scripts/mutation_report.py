#!/usr/bin/env python3
"""Mutation score of the core packages with mutmut (a periodic measurement, not part of .ci/run).

    python scripts/mutation_report.py gnc [--only deadband.py longitudinal.py]
        [--tests tests/gnc/test_deadband.py] [--deselect TEST_ID ...] [--max-children 1]
        [--rerun-survivors]

For each package (gnc, env, sensing) mutmut mutates src/starshade_<package>/ (or only the listed
modules) and runs that package's unit tests (tests/<package>/) against every mutant, in the work
directory .mutation/<package>/ (mutmut's `mutants/` copy lives there; nothing in src/ changes);
`--tests` narrows the tests to those of the mutated modules, `--deselect` leaves out slow statistical
tests by node id. `--rerun-survivors` runs the surviving mutants again (after tests were added: mutmut
otherwise keeps every earlier result). `--fresh-import GLOB` runs the matching mutants one by one in a
fresh pytest process: mutmut forks every mutant from a process that has already imported the code,
so a function called at import time (e.g. a table built at module level) keeps its unmutated result
and all its mutants "survive"; the fresh-process verdicts are kept in `fresh_import.json` in the
work directory and take the place of mutmut's (`--fresh-tests` narrows the tests they run).
Runs under `nice -n 19`: it is CPU-heavy and the machine is shared. Prints a Markdown table of
killed / survived per module and the score; the equivalent
mutants are listed with their reason in scripts/mutation_equivalent_<package>.txt (`name<TAB>reason`).
Score: killed / (killed + survived) over the mutants run so far, equivalent ones excluded.
Needs mutmut in the venv (`.venv/bin/pip install mutmut==3.8.1`). Re-running resumes: mutmut
keeps its results in the work directory.
"""
import argparse
import fnmatch
import json
import os
import re
import shutil
import subprocess
import sys
from collections import Counter, defaultdict
from pathlib import Path

import _bootstrap

ROOT = _bootstrap.ROOT
WORK = ROOT / '.mutation'
PACKAGES = ('gnc', 'env', 'sensing')
RESULT = re.compile(r'^\s+(\S+): (.+)$')


def _setup_cfg(package: str, only: list[str], tests: list[str], deselect: list[str]) -> str:
    others = [p for p in sorted((ROOT / 'src').iterdir()) if p.is_dir() and p.name != f'starshade_{package}'
              and p.name.startswith('starshade')]
    lines = ['[mutmut]', f'source_paths = src/starshade_{package}']
    if only:
        lines.append('only_mutate =\n' + '\n'.join(f'    src/starshade_{package}/{m}' for m in only))
    # The packages not mutated are copied as they are: mutmut takes src/ off sys.path.
    lines.append('also_copy =\n' + '\n'.join(f'    src/{p.name}' for p in others))
    selection = tests + [arg for test_id in deselect for arg in ('--deselect', test_id)]
    lines.append('pytest_add_cli_args_test_selection =\n' + '\n'.join(f'    {t}' for t in selection))
    lines.append('pytest_add_cli_args =\n    -p\n    no:cacheprovider\n    -q')
    return '\n'.join(lines) + '\n'


def _prepare(package: str, only: list[str], tests: list[str], deselect: list[str], restart: bool) -> Path:
    work = WORK / package
    work.mkdir(parents=True, exist_ok=True)
    for name in ('src', 'tests'):
        link = work / name
        if not link.exists():
            link.symlink_to(ROOT / name)
    cfg = work / 'setup.cfg'
    text = _setup_cfg(package, only, tests, deselect)
    if cfg.is_file() and cfg.read_text() != text and (work / 'mutants').exists():
        if not restart:
            # hours of measurement live there: never thrown away by a mistyped selection
            raise SystemExit(f'error: {work} holds a run of another selection (its setup.cfg); give the same '
                             '--only/--tests/--deselect, or --restart to discard that run')
        shutil.rmtree(work / 'mutants')
    cfg.write_text(text)
    return work


def _refresh_tests(work: Path) -> None:
    """mutmut copies tests/ into mutants/ once and never again: copy the current tests for a rerun."""
    copy = work / 'mutants' / 'tests'
    if copy.exists():
        shutil.rmtree(copy)
        shutil.copytree(ROOT / 'tests', copy)


def _equivalent(package: str) -> dict[str, str]:
    """The equivalent mutants of `package` and why (scripts/mutation_equivalent_<package>.txt)."""
    listed = ROOT / 'scripts' / f'mutation_equivalent_{package}.txt'
    if not listed.is_file():
        return {}
    out = {}
    for line in listed.read_text().splitlines():
        if line.strip() and not line.startswith('#'):
            name, _, reason = line.partition('\t')
            out[name.strip()] = reason.strip()
    return out


def _results(work: Path, mutmut: str) -> dict[str, str]:
    text = subprocess.run([mutmut, 'results', '--all', 'true'], cwd=work, capture_output=True, text=True,
                          check=True).stdout
    results = {m.group(1): m.group(2) for m in map(RESULT.match, text.splitlines()) if m}
    fresh = work / 'fresh_import.json'
    verdicts = json.loads(fresh.read_text()) if fresh.is_file() else {}
    pattern_file = work / 'fresh_import_glob.txt'
    if pattern_file.is_file():
        # mutmut's verdicts on import-time code are void: not run until a fresh process ran them.
        pattern = pattern_file.read_text().strip()
        results.update({n: 'not checked' for n in results if fnmatch.fnmatch(n, pattern)})
    results.update(verdicts)
    return results


def run_fresh_import(work: Path, mutmut: str, pattern: str, tests: list[str], deselect: list[str]) -> None:
    """Run the mutants matching `pattern` each in a new pytest process (the mutant active from the
    first import on) and record killed / survived in fresh_import.json."""
    fresh = work / 'fresh_import.json'
    verdicts = json.loads(fresh.read_text()) if fresh.is_file() else {}
    (work / 'fresh_import_glob.txt').write_text(pattern + '\n')
    names = [n for n in _results(work, mutmut) if fnmatch.fnmatch(n, pattern) and n not in verdicts]
    env = {k: v for k, v in os.environ.items() if k != 'PYTHONPATH'}
    env['PYTHONPATH'] = 'src'
    args = [arg for test_id in deselect for arg in ('--deselect', test_id)]
    for name in names:
        code = subprocess.run(['nice', '-n', '19', sys.executable, '-m', 'pytest', '-x', '-q', '-p', 'no:cacheprovider',
                               *tests, *args], cwd=work / 'mutants', env={**env, 'MUTANT_UNDER_TEST': name},
                              capture_output=True, check=False).returncode
        verdicts[name] = 'survived' if code == 0 else 'killed'
        fresh.write_text(json.dumps(verdicts, indent=1, sort_keys=True))
        print(f'{name}: {verdicts[name]}', file=sys.stderr)


def report(package: str, results: dict[str, str], equivalent: dict[str, str]) -> list[str]:
    """Markdown rows (module, mutants, killed, survived, equivalent, other, score) of one package."""
    by_module: dict[str, Counter] = defaultdict(Counter)
    for name, status in results.items():
        module = name.split('.x_')[0].split('.xǁ')[0]
        if status == 'survived' and name in equivalent:
            status = 'equivalent'
        by_module[module][status] += 1
    rows = []
    total = Counter()
    for module, c in sorted(by_module.items()):
        total.update(c)
        rows.append(_row(module, c))
    rows.append(_row(f'**starshade_{package}**', total))
    return rows


def _row(name: str, c: Counter) -> str:
    n = sum(c.values())
    other = n - c['killed'] - c['survived'] - c['equivalent'] - c['not checked']
    checked = c['killed'] + c['survived']
    score = f'{100.0 * c["killed"] / checked:.1f} %' if checked else '–'
    return (f'| {name} | {n} | {c["not checked"]} | {c["killed"]} | {c["survived"]} | {c["equivalent"]} | '
            f'{other} | {score} |')


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('packages', nargs='*', default=list(PACKAGES), choices=PACKAGES)
    ap.add_argument('--only', nargs='*', default=[], help='modules of the package to mutate (default: all)')
    ap.add_argument('--tests', nargs='*', default=[], help='test files to run (default: tests/<package>)')
    ap.add_argument('--deselect', nargs='*', default=[], help='test node ids to leave out (slow statistical tests)')
    ap.add_argument('--rerun-survivors', action='store_true', help='run the surviving mutants again')
    ap.add_argument('--mutants', nargs='*', default=[], metavar='GLOB', help='run only these mutants (mutmut globs)')
    ap.add_argument('--fresh-import', metavar='GLOB', help='run these mutants in fresh processes (import-time code)')
    ap.add_argument('--fresh-tests', nargs='*', default=[],
                    help='tests for --fresh-import (default: the run\'s selection), e.g. the ones that call that code')
    ap.add_argument('--max-children', type=int, default=1, help='parallel mutant runs')
    ap.add_argument('--report-only', action='store_true', help='tabulate the results of earlier runs')
    ap.add_argument('--restart', action='store_true',
                    help='discard the work directory\'s run of another selection and start afresh')
    ap.add_argument('--list-survivors', action='store_true',
                    help='after the table, each surviving (not equivalent) mutant with its diff')
    args = ap.parse_args()
    mutmut = str(Path(sys.executable).with_name('mutmut'))
    if not Path(mutmut).exists():
        print('error: mutmut is not installed: .venv/bin/pip install mutmut==3.8.1', file=sys.stderr)
        return 2
    print('| module | mutants | not yet run | killed | survived | equivalent | timeout / no tests / other | score |')
    print('|---|---|---|---|---|---|---|---|')
    survivors: list[tuple[Path, str]] = []
    for package in args.packages:
        equivalent = _equivalent(package)
        work = _prepare(package, args.only, args.tests or [f'tests/{package}'], args.deselect, args.restart)
        if not args.report_only:
            _refresh_tests(work)
        if args.fresh_import:
            run_fresh_import(work, mutmut, args.fresh_import, args.fresh_tests or args.tests or [f'tests/{package}'],
                             [] if args.fresh_tests else args.deselect)
        elif not args.report_only:
            names = list(args.mutants)
            if args.rerun_survivors:
                names = [name for name, status in _results(work, mutmut).items()
                         if status == 'survived' and name not in equivalent]
            env = {k: v for k, v in os.environ.items() if k != 'PYTHONPATH'}
            if names or not (args.rerun_survivors or args.mutants):
                subprocess.run(['nice', '-n', '19', mutmut, 'run', '--max-children', str(args.max_children), *names],
                               cwd=work, env=env, check=False, stdout=sys.stderr)
        results = _results(work, mutmut)
        for row in report(package, results, equivalent):
            print(row)
        if args.list_survivors:
            survivors.extend((work, n) for n, status in sorted(results.items())
                             if status == 'survived' and n not in equivalent)
    for work, name in survivors:
        diff = subprocess.run([mutmut, 'show', name], cwd=work, capture_output=True, text=True, check=False).stdout
        changed = [line for line in diff.splitlines() if line[:1] in '-+' and line[:3] not in ('---', '+++')]
        print(f'\n{name}\n' + '\n'.join(f'    {line}' for line in changed))
    return 0


if __name__ == '__main__':
    _bootstrap.ensure_venv()
    sys.exit(main())
