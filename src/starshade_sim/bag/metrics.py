"""The arrays a run's metrics need, read from its bag, and the estimation-error metric the report
and the plots share.

`load(bag)` deserialises only the topics the metrics need into numpy arrays (`RunData`). All
times are header stamps (sim time), never bag log times (docs/bag_tools.md).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from starshade_msgs_py.diagnostics import is_heartbeat
from starshade_msgs_py.stamps import header_ns, to_sim_ns
from starshade_msgs_py.topics import TOPIC_BY_NAME
from starshade_sim.bag.reader import BagReader, decode_columns, open_bag

# The topics the metrics read, with their contract types (starshade_msgs_py.topics).
TOPIC_TYPES = {t: TOPIC_BY_NAME[t].type for t in (
    '/truth/relative', '/truth/relative_accel', '/gnc/estimate', '/gnc/accel_estimate',
    '/gnc/thruster_cmd', '/gnc/delta_v_cmd', '/diagnostics')}
NEEDED_TOPICS = tuple(TOPIC_TYPES)


@dataclass
class Status:
    """One DiagnosticStatus with the stamp of its DiagnosticArray."""
    t_ns: int
    level: int
    name: str
    message: str
    values: dict[str, str]


@dataclass
class RunData:
    """The arrays the metrics need, sorted by stamp. Times in ns (int64)."""
    bag: str
    bag_kind: str
    warning: str | None
    counts: dict[str, int]
    types: dict[str, str]
    truth_t: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    truth_pos: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    truth_vel: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    acc_t: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    acc: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    est_t: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    est_pos: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    est_vel: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    est_pos_var: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    est_vel_var: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    aest_t: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    aest: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    aest_var: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    thr_t: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    thr: np.ndarray = field(default_factory=lambda: np.zeros((0, 16)))
    dv_t: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    dv: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    statuses: list[Status] = field(default_factory=list)


_DIAG3 = [0, 7, 14]     # x, y, z variances in a row-major 6×6 covariance


def _sorted(t, *cols):
    """Stamps and columns sorted by stamp (recovered bags come in file order)."""
    t = np.asarray(t, dtype=np.int64)
    order = np.argsort(t, kind='stable')
    return (t[order], *[np.asarray(c, dtype=float)[order] for c in cols])


def load(bag: BagReader | str | Path) -> RunData:
    """Deserialise the topics the metrics need from `bag` (an open BagReader or a path)."""
    if not isinstance(bag, BagReader):
        with open_bag(bag) as reader:
            return load(reader)
    data = RunData(str(bag.path), bag.kind, bag.warning, dict(bag.counts), dict(bag.topics))
    payloads: dict[str, list[bytes]] = {t: [] for t in NEEDED_TOPICS}
    thr_log: list[int] = []
    undecodable: dict[str, int] = {}
    diag_messages = 0
    for m in bag.messages(NEEDED_TOPICS):
        if m.msgtype != TOPIC_TYPES[m.topic]:
            continue                    # a foreign type on our topic name: not ours to analyse
        if m.topic == '/diagnostics':
            diag_messages += 1
            try:
                msg = bag.deserialize(m.data, m.msgtype)
            except Exception:      # damaged payload (see decode_columns)
                undecodable['/diagnostics'] = undecodable.get('/diagnostics', 0) + 1
                continue
            t = to_sim_ns(header_ns(msg.header), bag.epoch_ns)
            for s in msg.status:
                values = {kv.key: kv.value for kv in s.values}
                if is_heartbeat(values):
                    continue        # a node's periodic status summary, not an event
                data.statuses.append(Status(t, int(s.level), s.name, s.message, values))
            continue
        payloads[m.topic].append(m.data)
        if m.topic == '/gnc/thruster_cmd':
            # Float64MultiArray has no header: the bag log time (the recorder's time of the
            # latest /clock) is its only stamp.
            thr_log.append(to_sim_ns(m.log_ns, bag.epoch_ns))

    def cols(topic):
        if not payloads[topic]:
            return None
        c, bad = decode_columns(TOPIC_TYPES[topic], payloads[topic], epoch_ns=bag.epoch_ns)
        if bad:
            undecodable[topic] = bad
        return c or None

    if (c := cols('/truth/relative')) is not None:
        data.truth_t, data.truth_pos, data.truth_vel = _sorted(c['stamp_ns'], c['pos'], c['vel'])
    if (c := cols('/truth/relative_accel')) is not None:
        data.acc_t, data.acc = _sorted(c['stamp_ns'], c['lin'])
    if (c := cols('/gnc/estimate')) is not None:
        data.est_t, data.est_pos, data.est_vel, data.est_pos_var, data.est_vel_var = _sorted(
            c['stamp_ns'], c['pos'], c['vel'], c['pos_cov'][:, _DIAG3], c['vel_cov'][:, _DIAG3])
    if (c := cols('/gnc/accel_estimate')) is not None:
        data.aest_t, data.aest, data.aest_var = _sorted(c['stamp_ns'], c['lin'], c['cov'][:, _DIAG3])
    if (c := cols('/gnc/delta_v_cmd')) is not None:
        data.dv_t, data.dv = _sorted(c['stamp_ns'], c['vec'])
    if (c := cols('/gnc/thruster_cmd')) is not None:
        data.thr_t, data.thr = _sorted(thr_log, c['data'])
    data.statuses.sort(key=lambda s: s.t_ns)
    bag.check_counts({**{t: len(p) for t, p in payloads.items()}, '/diagnostics': diag_messages})
    if undecodable:
        bag.add_warning('undecodable (damaged) messages left out: '
                         + ', '.join(f'{t} {n}' for t, n in sorted(undecodable.items())))
    data.warning = bag.warning       # reading may have added to it
    return data


def finite_or_none(x) -> float | None:
    """JSON-safe float (None for NaN/inf/missing)."""
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def estimation_errors(data: RunData) -> tuple[dict, dict]:
    """Estimate − truth at identical stamps, per axis, with the filter's own 3σ. Returns the
    statistics per quantity (None without data) and, for plotting, per quantity the common
    stamps, errors and 3σ arrays."""
    out = {}

    def block(t_est, est, var, t_true, true):
        common, ie, it = np.intersect1d(t_est, t_true, assume_unique=False, return_indices=True)
        if len(common) == 0:
            return None
        err = est[ie] - true[it]
        three_sigma = 3.0 * np.sqrt(np.clip(var[ie], 0.0, None))
        res: dict[str, Any] = {'samples': len(common)}
        for a, name in enumerate('xyz'):
            e, s3 = err[:, a], three_sigma[:, a]
            res[name] = {'max_abs': finite_or_none(np.max(np.abs(e))), 'rms': finite_or_none(np.sqrt(np.mean(e ** 2))),
                         'mean': finite_or_none(np.mean(e)), 'median_3sigma': finite_or_none(np.median(s3)),
                         'final_3sigma': finite_or_none(s3[-1]),
                         'fraction_within_3sigma': finite_or_none(np.mean(np.abs(e) <= s3))}
        return res, common, err, three_sigma

    series = {}
    for key, args in (('position_m', (data.est_t, data.est_pos, data.est_pos_var, data.truth_t, data.truth_pos)),
                      ('velocity_mps', (data.est_t, data.est_vel, data.est_vel_var, data.truth_t, data.truth_vel)),
                      ('acceleration_mps2', (data.aest_t, data.aest, data.aest_var, data.acc_t, data.acc))):
        r = block(*args)
        out[key] = r[0] if r else None
        if r:
            series[key] = r[1:]
    return out, series
