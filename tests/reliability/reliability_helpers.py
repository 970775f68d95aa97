"""Shared by the reliability tests: start runs, follow their sim clock from outside, find and kill
their node processes, read bags independently of the code under test (plain rosbags)."""
from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path

import numpy as np
from domains import free_domain, start_on_a_free_domain, wait_graph_started
from sim_helpers import DEFAULT_EPOCH_NS, bag_epoch_ns

ROOT = Path(__file__).resolve().parents[2]
PYTHON = sys.executable
TIMEOUT_S = 300



def next_domain() -> int:
    """A free ROS domain of this test's own (tests/helpers/domains.py)."""
    return free_domain()


def script(name: str) -> list[str]:
    return [PYTHON, str(ROOT / 'scripts' / name)]


def start_run(out: Path, duration: int, *extra: str, seed: int = 3, domain: int | None = None,
              joining: Callable[[int], list[subprocess.Popen]] | None = None) -> subprocess.Popen:
    """A run of `duration` ticks, its domain in `.domain`. Without `domain`: on a free domain,
    returned once it started its first node (again on another one while refused, exit 3); with
    `domain`: started there and returned at once (a run refused on purpose, a start-up
    interrupted). `joining(domain)` starts what must be on the domain before the run (fault
    injectors, which wait for its environment), kept in `.joining` and stopped with a refused
    attempt."""
    def start(on: int) -> subprocess.Popen:
        beside = joining(on) if joining else []
        proc = subprocess.Popen([*script('run_formation.py'), '--no-progress', '--duration', str(duration),
                                 '--seed', str(seed), '--out', str(out), '--domain-id', str(on), *extra],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        proc.domain, proc.joining = on, beside        # type: ignore[attr-defined]
        return proc

    def stop_joining(proc: subprocess.Popen) -> None:
        for p in proc.joining:                          # type: ignore[attr-defined]
            p.kill()
            p.communicate()
    if domain is not None:
        return start(domain)
    return start_on_a_free_domain(start, refused=stop_joining)[0]


def finish(proc: subprocess.Popen, timeout: float = TIMEOUT_S) -> tuple[int, str, str]:
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired as exc:
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=60)
        raise AssertionError(f'run did not finish in {timeout} s: {err[-2000:]}') from exc
    return proc.returncode, out, err


def run(out: Path, duration: int, *extra: str, seed: int = 3) -> tuple[int, str, str]:
    """Run to the end on a free domain (`start_run`)."""
    return finish(start_run(out, duration, *extra, seed=seed))


def summary(out: Path) -> dict:
    return json.loads((Path(out) / 'summary.json').read_text())


# ----------------------------------------------------------------------------- processes

def run_pids(out: Path) -> dict[int, str]:
    """pid -> command line of every live process whose command line names the run's directory
    (its nodes: params.yaml or a params.restart-*.yaml inside it)."""
    key = str(Path(out).resolve()) + '/params'
    found = {}
    for d in Path('/proc').iterdir():
        if not d.name.isdigit():
            continue
        try:
            cmd = (d / 'cmdline').read_bytes().replace(b'\0', b' ').decode(errors='replace')
            state = (d / 'stat').read_text().rsplit(')', 1)[1].split()[0]
        except OSError:
            continue
        if key in cmd and state != 'Z':
            found[int(d.name)] = cmd
    return found


def node_pid(out: Path, entry: str) -> int | None:
    """The pid of a run's node by entry point ('estimator_main', 'main' of the env: 'starshade_env.node')."""
    hits = [pid for pid, cmd in run_pids(out).items() if entry in cmd]
    return hits[0] if len(hits) == 1 else None


ENTRY = {'starshade_env': 'from starshade_env.node import main', 'shear_sensor': 'import shear_main',
         'range_sensor': 'import range_main', 'attitude_sensor': 'import attitude_main',
         'estimator': 'import estimator_main', 'deadband_controller': 'import controller_main',
         'thrust_allocator': 'import allocator_main', 'recorder': 'from starshade_sim.run.recorder import main'}


def wait_pid(out: Path, node: str, timeout: float = 60.0, not_pid: int | None = None) -> int:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        pid = node_pid(out, ENTRY[node])
        if pid is not None and pid != not_pid:
            return pid
        time.sleep(0.05)
    raise AssertionError(f'no process of {node} for {out}')


# ----------------------------------------------------------------------------- sim clock from outside

class ClockProbe:
    """Follows /clock of a domain in a private rclpy context on a background thread."""

    def __init__(self, domain: int):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
        from rosgraph_msgs.msg import Clock
        self._rclpy = rclpy
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=domain)
        self.node = rclpy.create_node('reliability_probe', context=self.ctx, enable_rosout=False,
                                      start_parameter_services=False)
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)
        self.tick_s = -1.0
        self._subscribe = lambda: self.node.create_subscription(Clock, '/clock', self._on_clock, QoSProfile(
            history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE))
        self._subscribed = False
        self._stop = False
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _on_clock(self, msg) -> None:
        self.tick_s = (msg.clock.sec * 10**9 + msg.clock.nanosec - DEFAULT_EPOCH_NS) * 1e-9

    def _spin(self) -> None:
        while not self._stop:
            try:
                self.executor.spin_once(timeout_sec=0.02)
            except Exception:       # context shut down under us
                return

    def wait_tick(self, tick_s: float, timeout: float = 120.0, proc: subprocess.Popen | None = None) -> float:
        """Wait for sim time `tick_s`. The /clock subscription opens on the first call, once the
        run `proc` started its nodes: a subscriber of /clock before that makes the run refuse
        the domain."""
        if not self._subscribed:
            if proc is not None:
                wait_graph_started(proc, timeout)
            self._subscribe()
            self._subscribed = True
        deadline = time.monotonic() + timeout
        while self.tick_s < tick_s:
            if time.monotonic() > deadline or (proc is not None and proc.poll() is not None):
                raise AssertionError(f'sim time did not reach {tick_s} s (at {self.tick_s} s)')
            time.sleep(0.005)
        return self.tick_s

    def close(self) -> None:
        self._stop = True
        self._thread.join(5)
        self.executor.shutdown()
        self.node.destroy_node()
        self._rclpy.try_shutdown(context=self.ctx)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


# ----------------------------------------------------------------------------- bags

class Bag:
    """Everything the tests look at, read once: per-topic counts, diagnostics, truth, estimates,
    commands; every time in sim time (the bag's stamps less its epoch)."""

    def __init__(self, path: Path):
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore
        self.path = Path(path)
        epoch = bag_epoch_ns(self.path)

        def _stamp(h) -> int:
            return h.stamp.sec * 10**9 + h.stamp.nanosec - epoch
        self.counts: Counter = Counter()
        self.diags: list[tuple[int, str, str, dict]] = []
        self.truth: dict[int, np.ndarray] = {}
        self.estimates: list[tuple[int, np.ndarray]] = []
        self.delta_v: list[tuple[int, np.ndarray]] = []
        self.thruster: list[np.ndarray] = []
        self.clock: list[int] = []
        self.stamps: dict[str, list[int]] = {}      # header stamps of every stamped topic
        with AnyReader([self.path], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
            for c, _, raw in reader.messages():
                self.counts[c.topic] += 1
                topic = c.topic
                m = reader.deserialize(raw, c.msgtype)
                if hasattr(m, 'header') and topic != '/diagnostics':
                    self.stamps.setdefault(topic, []).append(_stamp(m.header))
                if topic == '/diagnostics':
                    t = _stamp(m.header)
                    self.diags += [(t, s.name, s.message, {kv.key: kv.value for kv in s.values}) for s in m.status]
                elif topic == '/truth/relative':
                    p = m.pose.pose.position
                    self.truth[_stamp(m.header)] = np.array([p.x, p.y, p.z])
                elif topic == '/gnc/estimate':
                    p = m.pose.pose.position
                    self.estimates.append((_stamp(m.header), np.array([p.x, p.y, p.z])))
                elif topic == '/gnc/delta_v_cmd':
                    v = m.vector
                    self.delta_v.append((_stamp(m.header), np.array([v.x, v.y, v.z])))
                elif topic == '/gnc/thruster_cmd':
                    self.thruster.append(np.array(m.data, dtype=float))
                elif topic == '/clock':
                    self.clock.append(m.clock.sec * 10**9 + m.clock.nanosec - epoch)
        self.diags.sort(key=lambda d: d[0])
        self.estimates.sort(key=lambda e: e[0])

    def rejected(self, name: str, topic: str) -> Counter:
        """reason -> count of 'rejected <topic>' diagnostics of node `name`."""
        return Counter(d[3].get('reason', d[2]) for d in self.diags
                       if d[1] == name and d[2].startswith(f'rejected {topic}'))

    def messages(self, name: str, prefix: str) -> list:
        return [d for d in self.diags if d[1] == name and d[2].startswith(prefix)]

    def missing_ticks(self, topic: str, ticks: int) -> list[int]:
        """Ticks (s) of 0..ticks-1 without a message of `topic` stamped at that tick."""
        have = {t // 10**9 for t in self.stamps.get(topic, []) if t % 10**9 == 0}
        return [k for k in range(ticks) if k not in have]

    def estimate_errors(self) -> list[tuple[int, float]]:
        """(stamp, lateral |estimate − truth|) per estimate."""
        return [(t, float(math.hypot(*(e[:2] - self.truth[t][:2])))) for t, e in self.estimates if t in self.truth]


def all_finite(arrays) -> bool:
    return all(np.isfinite(a).all() for a in arrays)


# ----------------------------------------------------------------------------- runs in the background

class Background:
    """DDS runs that mostly wait (timeouts, injectors) go on a small thread pool started with the
    session, so their waiting overlaps the tests that need the machine to themselves. A module
    lists them in BACKGROUND_RUNS = {name: body(out_dir) -> result}; its fixtures call result()."""

    def __init__(self, factory, workers: int = 2):
        from concurrent.futures import ThreadPoolExecutor
        self._factory = factory
        self._pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix='reliability-run')
        self._futures: dict = {}
        self._bodies: dict = {}

    def submit(self, name: str, body) -> None:
        if name not in self._futures:
            self._bodies[name] = body
            self._futures[name] = self._pool.submit(body, self._factory.mktemp(name))

    def result(self, name: str, body=None):
        if name not in self._futures:
            self.submit(name, body)
        return self._futures[name].result(timeout=2 * TIMEOUT_S)

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)
