"""Monte Carlo campaigns: many runs of one scenario, each with its own per-run dispersions, executed
on Dask (a local cluster of processes by default, any `dask.distributed` scheduler for a cluster)
and collected into `DIR/runs/run_NNNN.json`; `campaign_report` turns those files into the report.

Reproducibility: run i of a campaign with seed S uses the run seed `run_seed(S, i)`, derived from
(S, i) alone, so a run's result does not depend on the number of workers, on which worker ran it or
in which order runs finished. A sensitivity variant reruns the same run seeds with one factor's 3σ
zeroed; because `dispersions.draw` gives every quantity a stream of its own, every other draw stays
the same.

Resume: each finished run is written as soon as it arrives; re-running the same campaign into the
same directory skips runs that completed and retries those that failed. `DIR/campaign_config.json`
pins what defines the campaign (scenario file contents, seed, duration, mode, overrides) so that a
resume cannot silently mix runs of two different campaigns; only the number of runs may grow.
"""
from __future__ import annotations

import contextlib
import hashlib
import logging
import os
import subprocess
import sys
import time
import traceback
import zlib
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import dask
import numpy as np
from distributed import Client, LocalCluster, as_completed, get_worker
from tqdm import tqdm

from starshade_msgs_py import jsonio
from starshade_sim.run import dispersions
from starshade_sim.run.composed import ComposedRun
from starshade_sim.run.graph import DomainBusy, GraphRun
from starshade_sim.run.inprocess import run_inprocess
from starshade_sim.run.orchestrator import run_summary
from starshade_sim.run.scenario import DEFAULT_SCENARIO, DISPERSIONS, Scenario, ScenarioError, load_scenario, parse_set
from starshade_sim.run.setup import prepare_run
from starshade_sim.run.summary import write_summary

BASELINE = 'baseline'
NO_DISPERSIONS = 'no_dispersions'
MODES = ('inprocess', 'dds')
CONFIG_FILE = 'campaign_config.json'
SESSIONS_FILE = 'sessions.jsonl'     # one line per run_campaign call: command and timing

Override = tuple[str, str, Any]     # (node or 'dispersions', key, value)


class CampaignError(ValueError):
    """A campaign cannot start (inconsistent resume, bad override)."""


def run_seed(campaign_seed: int, index: int) -> int:
    """The seed of run `index` of the campaign seeded `campaign_seed`: a function of the pair only,
    and well spread even for neighbouring campaign seeds (SeedSequence hashing)."""
    return int(np.random.SeedSequence([int(campaign_seed), int(index)]).generate_state(1)[0])


def sensitivity_variants() -> dict[str, tuple[Override, ...]]:
    """One-factor-at-a-time variants: each dispersion factor zeroed (or switched off) alone, then
    all of them."""
    out = {f'no_{factor}': tuple((DISPERSIONS, key, dispersions.off_value(key)) for key in keys)
           for factor, keys in dispersions.FACTORS.items()}
    out[NO_DISPERSIONS] = ((DISPERSIONS, 'enabled', False),)
    return out


@dataclass(frozen=True)
class RunSpec:
    """Everything a worker needs to execute one run (picklable, no open resources)."""
    index: int
    seed: int
    duration_s: float
    scenario: str | None                    # scenario file; None = the packaged worst case
    overrides: tuple[Override, ...] = ()
    variant: str = BASELINE
    mode: str = 'inprocess'
    dds_dir: str | None = None              # DDS mode: run_formation.py's --out (shared filesystem)
    domain_base: int = 40
    composed: bool = False                  # DDS mode: every node in the worker process (ComposedRun)


def scenario_with(path: str | None, overrides: tuple[Override, ...]) -> Scenario:
    """Load a scenario, apply all (node, key, value) overrides, then validate it once."""
    return load_scenario(path).with_overrides(overrides)


def _run_scenario(path: str | None, overrides: tuple[Override, ...]) -> Scenario:
    """`scenario_with`, parsed and validated once per worker process for each scenario file
    content and overrides (a run reads its Scenario and never changes it)."""
    file = Path(path) if path is not None else DEFAULT_SCENARIO
    try:
        # the content is part of the key: an edited file is parsed again
        key = (path, hashlib.sha256(file.read_bytes()).hexdigest(), repr(overrides))
    except OSError:
        return scenario_with(path, overrides)       # the loader says what is wrong
    if key not in _SCENARIOS:
        if len(_SCENARIOS) >= _MAX_SCENARIOS:
            _SCENARIOS.clear()
        _SCENARIOS[key] = scenario_with(path, overrides)
    return _SCENARIOS[key]


_SCENARIOS: dict[tuple[str | None, str, str], Scenario] = {}
_MAX_SCENARIOS = 32         # a sensitivity study uses ten override sets, a comparison two files


def parse_override(text: str) -> Override:
    """`NODE.KEY=VALUE` (VALUE as scenario YAML), as run_formation.py's --set (`scenario.parse_set`)."""
    try:
        return parse_set(text)
    except ScenarioError as e:
        raise CampaignError(str(e)) from None


# ----------------------------------------------------------------------------- one run (on a worker)

def execute_run(spec: RunSpec) -> dict[str, Any]:
    """Execute one run and return its record; never raises, so one bad run cannot stop a campaign
    (and Dask does not retry what is a property of the run rather than of the worker)."""
    t0, cpu0 = time.perf_counter(), time.process_time()
    record: dict[str, Any] = {
        'index': spec.index, 'seed': spec.seed, 'variant': spec.variant, 'mode': spec.mode,
        'duration_s': spec.duration_s, 'overrides': [list(o) for o in spec.overrides], 'error': None,
    }
    try:
        scenario = _run_scenario(spec.scenario, spec.overrides)
        # The initial-estimate error is drawn but only its sum with the true state reaches the
        # estimator; keep the error itself for the sensitivity analysis.
        record['estimate_error'] = dispersions.draw(scenario.dispersions(), spec.seed).estimate_error.tolist()
        if spec.mode == 'inprocess':
            record['run_info'], record['summary'] = _run_inprocess(scenario, spec)
        else:
            record['run_info'], record['summary'] = _run_dds(scenario, spec)
    except Exception as e:
        record.update(error=f'{type(e).__name__}: {e}', traceback=traceback.format_exc())
    record['worker'] = _worker_name()
    record['wall_s'] = time.perf_counter() - t0
    # CPU time of this process (in DDS mode the nodes' CPU is in summary.cpu_s_by_node): unlike
    # wall time it does not grow when other jobs share the cores.
    record['cpu_s'] = time.process_time() - cpu0
    return record


def _run_inprocess(scenario: Scenario, spec: RunSpec) -> tuple[dict, dict]:
    setup = prepare_run(scenario, spec.seed, spec.duration_s)
    return setup.run_info(), run_inprocess(setup)


def _run_dds(scenario: Scenario, spec: RunSpec) -> tuple[dict, dict]:
    """The real node graph, on a ROS domain of this worker's own. If the domain is taken
    (another campaign or an engineer's run), try two others."""
    if spec.dds_dir is None:
        raise CampaignError('DDS mode needs RunSpec.dds_dir')
    out = Path(spec.dds_dir)
    out.mkdir(parents=True, exist_ok=True)
    setup = prepare_run(scenario, spec.seed, spec.duration_s)
    slot = _worker_slot()
    busy = None
    for attempt in range(3):
        domain = (spec.domain_base + slot + 64 * attempt) % 233
        try:
            run_class = ComposedRun if spec.composed else GraphRun
            stats, completed, interrupted = run_class(setup, out, None, 'mcap', False, domain).run()
            break
        except DomainBusy as e:
            busy = e
    else:
        raise RuntimeError(f'no free ROS domain: {busy}')
    summary = run_summary(setup, stats, completed, interrupted, scenario, None)
    write_summary(out / 'summary.json', summary)
    if not completed:
        raise RuntimeError(f'the DDS run did not complete (domain {domain}); see {out / "logs"}')
    return {k: summary.pop(k) for k in setup.run_info() if k in summary}, summary


def _worker_name() -> str | None:
    try:
        return str(get_worker().name)
    except (ImportError, ValueError):
        return None


def _worker_slot() -> int:
    """A small integer distinct per worker of a LocalCluster (their names are 0..W-1); workers of
    a remote cluster get a stable hash of their name."""
    name = _worker_name()
    if name is None:
        return 0
    return int(name) if name.isdigit() else zlib.crc32(name.encode()) % 100


# ----------------------------------------------------------------------------- the campaign

@dataclass
class CampaignConfig:
    """What defines a campaign. `identity()` is what a resume must match."""
    runs: int = 60
    duration_s: float = 21600.0
    seed: int = 1
    scenario: str | None = None
    mode: str = 'inprocess'
    overrides: list[Override] = field(default_factory=list)
    sensitivity: bool = False
    sensitivity_runs: int = 10
    domain_base: int = 40
    # DDS mode: ComposedRun instead of GraphRun. Not part of identity(): both fly the same runs.
    composed: bool = False

    def scenario_sha256(self) -> str:
        """SHA-256 of the scenario file (the packaged default when none is given)."""
        path = Path(self.scenario) if self.scenario is not None else DEFAULT_SCENARIO
        return hashlib.sha256(path.read_bytes()).hexdigest()

    def identity(self) -> dict[str, Any]:
        """What makes two campaigns the same (resume refuses a different one)."""
        return {'seed': self.seed, 'duration_s': float(self.duration_s), 'mode': self.mode,
                'scenario_sha256': self.scenario_sha256(),
                'overrides': [list(o) for o in self.overrides]}

    def to_json(self) -> dict[str, Any]:
        """The configuration as plain JSON data."""
        return {**asdict(self), 'overrides': [list(o) for o in self.overrides],
                'scenario_sha256': self.scenario_sha256()}


def load_config(out: Path) -> CampaignConfig:
    """The config a campaign directory was run with."""
    path = out / CONFIG_FILE
    if not path.is_file():
        raise CampaignError(f'{out}: no {CONFIG_FILE}; not a campaign directory')
    saved = dict(jsonio.loads(path.read_text())['config'])
    saved.pop('scenario_sha256', None)
    saved['overrides'] = [tuple(o) for o in saved['overrides']]
    return CampaignConfig(**saved)


def plan(config: CampaignConfig, out: Path) -> list[RunSpec]:
    """Every run of the campaign: the baseline runs, then (with `sensitivity`) each one-factor
    variant over the first `sensitivity_runs` run seeds."""
    variants: dict[str, tuple[range, tuple[Override, ...]]] = {BASELINE: (range(config.runs), ())}
    if config.sensitivity:
        subset = range(min(config.sensitivity_runs, config.runs))
        variants.update({name: (subset, ov) for name, ov in sensitivity_variants().items()})
    specs = []
    for variant, (indices, extra) in variants.items():
        for i in indices:
            spec = RunSpec(index=i, seed=run_seed(config.seed, i), duration_s=float(config.duration_s),
                           scenario=config.scenario, overrides=(*((node, key, value) for node, key, value in config.overrides), *extra),
                           variant=variant, mode=config.mode, domain_base=config.domain_base,
                           composed=config.composed)
            if config.mode == 'dds':
                spec = replace(spec, dds_dir=str(run_path(out, spec).with_suffix('.dds').resolve()))
            specs.append(spec)
    return specs


def run_path(out: Path, spec_or_record: RunSpec | dict) -> Path:
    """DIR/runs/run_0007.json for the baseline, DIR/sensitivity/<variant>/run_0007.json otherwise."""
    if isinstance(spec_or_record, RunSpec):
        variant, index = spec_or_record.variant, spec_or_record.index
    else:
        variant, index = spec_or_record['variant'], spec_or_record['index']
    folder = out / 'runs' if variant == BASELINE else out / 'sensitivity' / variant
    return folder / f'run_{index:04d}.json'


def load_record(path: Path) -> dict[str, Any] | None:
    """A run file, or None if it is missing or unreadable (a run interrupted while being written
    is simply run again)."""
    try:
        return jsonio.loads(path.read_text())
    except (OSError, ValueError):
        return None


def is_complete(record: dict[str, Any] | None) -> bool:
    """Whether a run record exists and holds a summary (no error)."""
    return record is not None and bool(record) and record.get('error') is None and 'summary' in record


def write_record(out: Path, record: dict[str, Any]) -> Path:
    """Write atomically, so that a crash leaves either the old file or the new one."""
    path = run_path(out, record)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix('.json.tmp')
    jsonio.write_json(tmp, record, indent=1)
    os.replace(tmp, path)
    return path


def check_resume(config: CampaignConfig, out: Path) -> None:
    """Refuse to add runs of a different campaign to `out`; record the config otherwise."""
    path = out / CONFIG_FILE
    if path.is_file():
        previous = jsonio.loads(path.read_text())
        mine = config.identity()
        diff = [k for k in mine if previous.get('identity', {}).get(k) != mine[k]]
        if diff:
            raise CampaignError(f'{out} holds a different campaign (differs in: {", ".join(diff)}); '
                                f'choose another --out')
    out.mkdir(parents=True, exist_ok=True)
    jsonio.write_json(path, {'identity': config.identity(), 'config': config.to_json()}, indent=1)


@contextlib.contextmanager
def dask_client(workers: int = 2, scheduler: str | None = None, memory_limit: str = '1GB') -> Iterator[Any]:
    """A Client of an existing scheduler, or of a LocalCluster of single-threaded processes (the
    cores are single-threaded Python: processes, not threads, give parallelism) without the
    workers' profiler. The dashboard takes a random free port, so that several campaigns on one
    machine do not fight over 8787."""
    if scheduler is not None:
        with Client(scheduler) as client:
            yield client
        return
    # The workers' statistical profiler (the dashboard's Profile page) samples every thread's
    # stack each 10 ms under the GIL: 10-25 % of a run's CPU here. The workers take the config as set
    # when the cluster starts them.
    with dask.config.set({'distributed.worker.profile.enabled': False}), \
            LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, memory_limit=memory_limit,
                         dashboard_address=':0', silence_logs=logging.ERROR) as cluster, Client(cluster) as client:
        yield client


def run_campaign(config: CampaignConfig, out: Path, client: Any,
                 run_fn: Callable[[RunSpec], dict[str, Any]] = execute_run,
                 progress: bool = True, command: str | None = None) -> dict[str, Any]:
    """Execute every run of `config` not yet completed in `out` on `client`; return the timing of
    this session, also appended (with `command`) to DIR/sessions.jsonl for the report. `run_fn` is
    the per-run function shipped to the workers (tests substitute one)."""
    check_resume(config, out)
    specs = plan(config, out)
    todo = [s for s in specs if not is_complete(load_record(run_path(out, s)))]
    t0 = time.perf_counter()
    futures = {client.submit(run_fn, spec, pure=False, key=f'run-{spec.variant}-{spec.index}-{spec.seed}-'
                             f'{time.time_ns()}'): spec for spec in todo}
    failed = 0
    bar = tqdm(total=len(specs), initial=len(specs) - len(todo), unit='run', desc='campaign',
               dynamic_ncols=True, file=sys.stderr, disable=not progress)
    try:
        for future in as_completed(futures):
            spec = futures[future]
            try:
                record = future.result()
            except Exception as e:
                record = {'index': spec.index, 'seed': spec.seed, 'variant': spec.variant, 'mode': spec.mode,
                          'duration_s': spec.duration_s, 'error': f'{type(e).__name__}: {e}',
                          'traceback': traceback.format_exc()}
            write_record(out, record)
            failed += record.get('error') is not None
            bar.set_postfix_str(f'failed {failed}', refresh=False)
            bar.update(1)
    finally:
        bar.close()
        for future in futures:
            future.cancel()
    wall = time.perf_counter() - t0
    timing = {'command': command, 'code': code_version(), 'finished_utc': time.strftime('%Y-%m-%dT%H:%M:%SZ', time.gmtime()),
              'runs_executed': len(todo), 'runs_skipped': len(specs) - len(todo), 'runs_failed': failed,
              'wall_s': wall, 'runs_per_min': 60.0 * len(todo) / wall if todo and wall > 0 else None,
              'workers': len(client.scheduler_info().get('workers', {}))}
    with open(out / SESSIONS_FILE, 'a') as f:
        f.write(jsonio.dumps(timing) + '\n')
    return timing


def code_version() -> dict[str, Any]:
    """The commit the runs were made with, the source files that differed from it and a hash of
    every source file: results depend on the working tree the workers imported, not only on the
    commit. (Workers import the code once, at their first run, so one session uses one version.)"""
    root = Path(__file__).resolve().parents[3]
    digest = hashlib.sha256()
    for path in sorted((root / 'src').rglob('*.py')):
        digest.update(str(path.relative_to(root)).encode() + b'\0' + path.read_bytes())
    try:
        commit = subprocess.run(['git', 'rev-parse', 'HEAD'], cwd=root, capture_output=True, text=True,
                                check=True).stdout.strip()
        status = subprocess.run(['git', 'status', '--porcelain', '--', 'src'], cwd=root, capture_output=True,
                                text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        commit, status = None, ''
    return {'commit': commit, 'modified_src': sorted(line[3:] for line in status.splitlines()),
            'src_sha256': digest.hexdigest()}


def load_sessions(out: Path) -> list[dict[str, Any]]:
    """Every session that executed runs into `out`, oldest first."""
    path = out / SESSIONS_FILE
    return [jsonio.loads(line) for line in path.read_text().splitlines() if line.strip()] if path.is_file() else []


def collect(config: CampaignConfig, out: Path) -> dict[str, list[dict[str, Any]]]:
    """The records of the campaign's planned runs, by variant, in run-index order (missing runs,
    e.g. of an interrupted session, are left out)."""
    by_variant: dict[str, list[dict[str, Any]]] = {}
    for spec in plan(config, out):
        record = load_record(run_path(out, spec))
        if record is not None:
            by_variant.setdefault(spec.variant, []).append(record)
    return by_variant
