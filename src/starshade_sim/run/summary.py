"""Run statistics, accumulated from the same dataclasses in both modes: the in-process loop feeds
them directly, the DDS recorder feeds them from the messages it records."""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from starshade_msgs_py.diagnostics import DiagMessage, is_heartbeat, is_rejection
from starshade_msgs_py.jsonio import write_json
from starshade_msgs_py.requirements import CORRECTION_REASON, classify_drifts, lateral_met, longitudinal_met
from starshade_msgs_py.stamps import ns_to_s
from starshade_msgs_py.topics import NODE_CONTROLLER, NODE_ENV
from starshade_msgs_py.types import Diagnostic, Level, RelativeAcceleration, RelativeState, ThrusterCommand


@dataclass
class Burn:
    """One burn decision of the controller as the summary counts it."""
    t_s: float
    reason: str                 # 'inner' (nominal) or 'outer' (correction)
    lateral_dv_mps: float
    longitudinal_dv_mps: float


@dataclass
class RunStats:
    """Accumulates what summary.json reports. `distance_m` is the nominal LOS distance d."""
    distance_m: float
    targeting_radius_m: float
    ticks: int = 0
    max_lateral_m: float = 0.0
    max_abs_longitudinal_m: float = 0.0
    lateral_accel_sum: float = 0.0
    thruster_burns: int = 0
    burns: list[Burn] = field(default_factory=list)
    delta_v_total_mps: float = 0.0
    propellant_used_kg: float = 0.0
    rejected: dict[str, int] = field(default_factory=dict)
    faults: list[str] = field(default_factory=list)
    parameter_changes: list[dict[str, Any]] = field(default_factory=list)
    last_lateral_m: float = 0.0
    last_t_s: float = 0.0

    def add_truth(self, relative: RelativeState, accel: RelativeAcceleration) -> None:
        """Account one tick of truth."""
        x, y, z = np.asarray(relative.position, float).tolist()     # floats: this runs every tick
        ax, ay, _ = np.asarray(accel.acceleration, float).tolist()
        self.ticks += 1
        self.last_lateral_m = math.hypot(x, y)
        self.last_t_s = ns_to_s(relative.stamp_ns)
        self.max_lateral_m = max(self.max_lateral_m, self.last_lateral_m)
        self.max_abs_longitudinal_m = max(self.max_abs_longitudinal_m, abs(z - self.distance_m))
        self.lateral_accel_sum += math.hypot(ax, ay)

    def add_tick(self, relative: RelativeState, accel: RelativeAcceleration, cmd: ThrusterCommand,
                 diagnostics: tuple[list[Diagnostic], ...]) -> None:
        """Account one whole tick: its truth, its thruster command and its diagnostics (one
        list per node, in the order they are reported; most are empty)."""
        self.add_truth(relative, accel)
        if cmd.is_burn:
            self.thruster_burns += 1
        for diags in diagnostics:
            if diags:
                self.add_diagnostics(diags)

    def add_thruster_command(self, cmd: ThrusterCommand) -> None:
        """Account one thruster command."""
        if cmd.is_burn:
            self.thruster_burns += 1

    def add_diagnostics(self, diags: list[Diagnostic]) -> None:
        """Account the diagnostics of one tick (burns, rejections, faults)."""
        for d in diags:
            if is_heartbeat(d.values):
                continue
            if d.name == NODE_CONTROLLER and d.message == DiagMessage.BURN:
                self.burns.append(Burn(ns_to_s(d.stamp_ns), d.values.get('reason', '?'),
                                       float(d.values.get('lateral_dv_mps', 'nan')),
                                       float(d.values.get('longitudinal_dv_mps', 'nan'))))
            elif d.name == NODE_ENV and d.message == DiagMessage.BURN_EXECUTED:
                dv = [float(d.values.get(k, 0.0)) for k in ('delta_v_x_mps', 'delta_v_y_mps', 'delta_v_z_mps')]
                self.delta_v_total_mps += float(np.linalg.norm(dv))
                self.propellant_used_kg += float(d.values.get('propellant_kg', 0.0))
            elif d.message == DiagMessage.PARAMETER_SET:
                self.parameter_changes.append({'t_s': ns_to_s(d.stamp_ns), 'node': d.name, 'key': d.values.get('key'),
                                               'old': d.values.get('old'), 'new': d.values.get('new')})
            elif is_rejection(d.message):
                key = f"{d.name}: {d.values.get('reason', d.message)}"
                # a rate-limited report (foreign publishers) stands for `count` rejections
                self.rejected[key] = self.rejected.get(key, 0) + int(d.values.get('count', 1))
            elif d.level >= Level.ERROR:
                self.faults.append(f'{ns_to_s(d.stamp_ns):.0f} s {d.name}: {d.message}')

    def summary(self) -> dict:
        """The statistics of summary.json."""
        # None where a value does not exist (no tick, no drift): summary.json writes it as null,
        # so a summary read back from disk is the summary computed.
        mean_accel = self.lateral_accel_sum / self.ticks if self.ticks else None
        ideal = 4.0 * math.sqrt(self.targeting_radius_m / mean_accel) if mean_accel else None
        times = [b.t_s for b in self.burns]
        drifts = classify_drifts(times, [b.reason == CORRECTION_REASON for b in self.burns])

        def mean(x):
            return float(np.mean(x)) if len(x) else None
        lateral_ok = lateral_met(self.max_lateral_m)
        longitudinal_ok = longitudinal_met(self.max_abs_longitudinal_m)
        return {
            'ticks': self.ticks,
            'max_lateral_m': float(self.max_lateral_m),
            'max_abs_longitudinal_m': float(self.max_abs_longitudinal_m),
            'burns': len(self.burns),
            'correction_burns': sum(1 for b in self.burns if b.reason == CORRECTION_REASON),
            'thruster_burns': self.thruster_burns,
            'burn_times_s': times,
            'burn_reasons': [b.reason for b in self.burns],
            'drift_times_s': [float(x) for x in drifts.duration_s],
            'mean_drift_s': mean(drifts.duration_s),
            'mean_nominal_drift_s': mean(drifts.nominal_s),
            'mean_drift_after_correction_s': mean(drifts.corrected_s),
            'ideal_drift_s': ideal,
            'mean_lateral_accel_mps2': mean_accel,
            'targeting_radius_m': self.targeting_radius_m,
            'formation_distance_m': self.distance_m,
            'delta_v_total_mps': self.delta_v_total_mps,
            'delta_v_lateral_commanded_mps': float(sum(b.lateral_dv_mps for b in self.burns)),
            'delta_v_longitudinal_commanded_mps': float(sum(b.longitudinal_dv_mps for b in self.burns)),
            'propellant_used_kg': self.propellant_used_kg,
            'rejected_inputs': dict(self.rejected),
            'faults': list(self.faults),
            'parameter_changes': sorted(self.parameter_changes, key=lambda c: (c['t_s'], c['node'], c['key'])),
            'lateral_requirement_met': lateral_ok,
            'longitudinal_requirement_met': longitudinal_ok,
            'requirement_met': lateral_ok and longitudinal_ok,
        }


def write_summary(path: Path, summary: dict[str, Any]) -> None:
    """Write a run's summary.json."""
    write_json(path, summary)
