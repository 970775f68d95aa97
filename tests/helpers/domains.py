"""The one place every test finds a ROS domain of its own: a domain is taken only when it is free
— no other participant's node seen on it during a discovery wait — and locked for this test
process (a lock file per domain, shared by every test session on the machine), so neither another
test session nor an engineer's or another helper's graph can meet a test's graph. A run that still
finds its domain busy (exit 3: someone arrived after the probe, such as another graph that restarts
its runs every few seconds) is started again on another one: `start_on_a_free_domain` for a run
followed live, `run_on_a_free_domain` for one run to its end."""
from __future__ import annotations

import fcntl
import os
import random
import subprocess
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

# Domains 1–232 (0 is everyone's default); those that older test suites on this machine use
# without probing (60–99, 120–199) come last.
_PREFERRED = [d for d in range(1, 233) if not (60 <= d < 100 or 120 <= d < 200)]
_FALLBACK = [d for d in range(1, 233) if d not in _PREFERRED]
_LOCK_DIR = Path(tempfile.gettempdir()) / 'starshade-test-domains'
DISCOVERY_WAIT_S = 1.0
# Domains a caller tries when each in turn turns out busy after its probe (run exit 3, DomainBusy).
DOMAIN_ATTEMPTS = 3

_held: dict[int, int] = {}          # domain -> open lock file descriptor (held for the process)
_order = random.Random(os.getpid())


def _lock(domain: int) -> bool:
    _LOCK_DIR.mkdir(exist_ok=True)
    fd = os.open(_LOCK_DIR / f'{domain}.lock', os.O_CREAT | os.O_RDWR, 0o666)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        return False
    _held[domain] = fd
    return True


def _unlock(domain: int) -> None:
    os.close(_held.pop(domain))


def domain_is_empty(domain: int, wait_s: float = DISCOVERY_WAIT_S) -> bool:
    """No node but our probe seen on `domain` during `wait_s` of discovery."""
    import rclpy
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain)
    try:
        node = rclpy.create_node(f'domain_probe_{os.getpid()}', context=ctx, enable_rosout=False,
                                 start_parameter_services=False)
        deadline = time.monotonic() + wait_s
        while time.monotonic() < deadline:
            if [n for n, _ in node.get_node_names_and_namespaces() if n != node.get_name()]:
                return False
            time.sleep(0.05)
        return True
    finally:
        rclpy.try_shutdown(context=ctx)


def free_domain() -> int:
    """A ROS domain nobody uses, locked for this process (never handed out twice by it)."""
    for pool in (_PREFERRED, _FALLBACK):
        candidates = [d for d in pool if d not in _held]
        _order.shuffle(candidates)
        for domain in candidates:
            if not _lock(domain):
                continue
            if domain_is_empty(domain):
                return domain
            _unlock(domain)
    raise RuntimeError(f'no free ROS domain (this process holds {len(_held)})')


def start_on_a_free_domain(start: Callable[[int], subprocess.Popen], timeout: float = 120.0,
                           refused: Callable[[subprocess.Popen], None] = lambda proc: None,
                           started: Callable[[subprocess.Popen, float], None] | None = None,
                           ) -> tuple[subprocess.Popen, int]:
    """`start(domain)` (an orchestrator process) on a free domain, returned with that domain once
    `started(proc, timeout)` returned (by default `wait_graph_started`: its check of the domain is
    behind it and a probe may join; it raises AssertionError once the run has exited); started
    again on another free domain when it was refused (exit 3), after `refused(proc)` (to stop what
    `start` started beside it)."""
    from starshade_sim.run.orchestrator import EXIT_DOMAIN_BUSY
    for attempt in range(DOMAIN_ATTEMPTS):
        domain = free_domain()
        proc = start(domain)
        try:
            (started or wait_graph_started)(proc, timeout)
            return proc, domain
        except AssertionError:
            if proc.poll() is None:         # started no node in `timeout`
                proc.kill()
                proc.communicate()
                raise
            if proc.returncode != EXIT_DOMAIN_BUSY or attempt == DOMAIN_ATTEMPTS - 1:
                raise
            proc.communicate()              # the refused run's one line: closes its pipes
            refused(proc)
    raise AssertionError('unreachable')


def run_on_a_free_domain(run: Callable[[int], subprocess.CompletedProcess]) -> subprocess.CompletedProcess:
    """`run(domain)` (an orchestrator run to its end) on a free domain, again on another one while
    it is refused (exit 3, nothing started)."""
    from starshade_sim.run.orchestrator import EXIT_DOMAIN_BUSY
    for _ in range(DOMAIN_ATTEMPTS):
        result = run(free_domain())
        if result.returncode != EXIT_DOMAIN_BUSY:
            break
    return result


def wait_graph_started(proc: subprocess.Popen, timeout: float = 120.0) -> None:
    """Wait until the orchestrator `proc` started its first node: its check that nobody else uses
    the domain's topics is then done, so a probe or an injector may join."""
    deadline = time.monotonic() + timeout
    while not _children(proc.pid):
        if proc.poll() is not None or time.monotonic() > deadline:
            raise AssertionError(f'the run started no node (exit code {proc.poll()})')
        time.sleep(0.02)


def _children(pid: int) -> list[int]:
    found = []
    for d in Path('/proc').iterdir():
        if d.name.isdigit():
            try:
                if int((d / 'stat').read_text().rsplit(')', 1)[1].split()[1]) == pid:
                    found.append(int(d.name))
            except (OSError, IndexError, ValueError):
                continue
    return found
