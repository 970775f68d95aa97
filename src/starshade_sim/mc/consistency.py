"""Estimator consistency in closed-loop runs, against the truth model's own errors.

The estimator's unit tests feed it data drawn from its own assumptions. Here it flies the whole
in-process loop of a scenario: the measurements come from the sensor cores (per-run tag bias,
clock drift, the 1 s systematic delay it does not know, jitter, the conservative shear model), the
burns from the environment's thrusters (delay variation, magnitude and angle biases and
variations, the mass error, the finite burn on the spinning body) and the dynamics from the
DE421 environment (the real, slowly varying differential acceleration). Two statistics:

- NEES (normalised estimation error squared) eᵀP⁻¹e of the published estimate against the truth
  at the same tick, per block of states (lateral position, lateral velocity, lateral acceleration,
  all 9). For a consistent filter the mean over N independent runs at one instant is distributed
  as χ²(N·d)/N (d the block's dimension). Runs are independent, instants within a run are not, so
  the test statistic is taken across runs at fixed checkpoints. The tick at which a burn is under
  way is skipped (the filter models the burn as an impulse at thrust start; the truth is halfway
  through it): a checkpoint falling there uses the next tick.
- NIS (normalised innovation squared) of every shear and range sample the filter used. For a
  consistent filter the innovations are white, so the mean over all n samples of all runs is
  χ²(n·d)/n distributed, and 1 % of them exceed the χ²(d) 99 % quantile.

Bounds are two-sided at a family-wise level `alpha` split evenly over every checked statistic
(Bonferroni), so a consistent filter fails the whole check with probability ≤ alpha.
"""
from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from scipy import stats

from starshade_msgs_py.stamps import NS_PER_S
from starshade_sim.run.inprocess import run_inprocess
from starshade_sim.run.scenario import Scenario
from starshade_sim.run.setup import prepare_run

BLOCKS: dict[str, tuple[int, ...]] = {
    'lateral_position': (0, 1),
    'lateral_velocity': (3, 4),
    'lateral_acceleration': (6, 7),
    'all_9': tuple(range(9)),
}
NIS_DOF = {'/sensors/shear': 2, '/sensors/range': 1}


def nees(error: np.ndarray, covariance: np.ndarray, states: Sequence[int]) -> float:
    """eᵀP⁻¹e over `states`, computed on the correlation matrix (the variances span ~1e-15..1e5).

    Parameters
    ----------
    error : numpy.ndarray
        Estimate minus truth, (9,) [p, v, a] in F.
    covariance : numpy.ndarray
        The estimate's (9, 9) covariance.
    states : sequence of int
        Indices of the block.

    Returns
    -------
    float
    """
    idx = list(states)
    C = covariance[np.ix_(idx, idx)]
    sd = np.sqrt(np.diag(C))
    z = error[idx] / sd
    return float(z @ np.linalg.solve(C / np.outer(sd, sd), z))


class _Recorder:
    """Per-tick observer of one in-process run: NEES at the checkpoints, every used sample's NIS."""

    def __init__(self, checkpoints_ns: list[int]):
        self._due = sorted(checkpoints_ns)
        self.nees: dict[int, dict[str, float]] = {}
        self.nis: dict[str, list[float]] = {topic: [] for topic in NIS_DOF}
        self._burn_tick: int | None = None          # tick at which the last commanded burn is under way

    def __call__(self, truth, estimate, command, estimator) -> None:
        t_ns = truth.stamp_ns
        for topic, value in estimator.last_nis.items():
            self.nis[topic].append(value)
        burning = self._burn_tick == t_ns
        if self._due and t_ns >= self._due[0] and not burning:
            x = np.concatenate([estimate.position, estimate.velocity, estimate.acceleration])
            x_true = np.concatenate([truth.relative.position, truth.relative.velocity,
                                     truth.relative_accel.acceleration])
            P = np.asarray(estimate.covariance, dtype=float)
            self.nees[self._due.pop(0)] = {name: nees(x - x_true, P, idx) for name, idx in BLOCKS.items()}
        if command.is_burn:
            # Thrust starts one command delay (1 s) after the command: under way at the next tick.
            self._burn_tick = t_ns + round(estimator.config.command_delay_s * NS_PER_S)


def closed_loop(scenario: Scenario, seeds: Sequence[int], duration_s: float, checkpoints_s: Sequence[float],
                alpha: float = 0.01) -> dict[str, Any]:
    """NEES and NIS of the estimator over closed-loop in-process runs of `scenario`.

    Parameters
    ----------
    scenario : Scenario
        The scenario to fly (dispersions drawn per seed as in a campaign).
    seeds : sequence of int
        Run seeds; the runs are independent.
    duration_s : float
        Sim time per run (s).
    checkpoints_s : sequence of float
        Instants at which the NEES is taken in every run (s, below duration_s).
    alpha : float
        Family-wise probability that a consistent filter falls outside some bound.

    Returns
    -------
    dict
        'nees': per block, dof, per-checkpoint mean over runs and two-sided bounds; 'nis': per
        topic, dof, samples, mean, bounds, fraction above the χ²(d) 99 % quantile and its bounds;
        'inside': whether every statistic is within its bounds. Strict JSON (no NaN).
    """
    checkpoints_ns = [round(c * NS_PER_S) for c in checkpoints_s]
    recorders = []
    for seed in seeds:
        rec = _Recorder(checkpoints_ns)
        run_inprocess(prepare_run(scenario, int(seed), float(duration_s)), observer=rec)
        recorders.append(rec)
    n_runs = len(recorders)
    n_tests = len(BLOCKS) * len(checkpoints_ns) + 2 * len(NIS_DOF)
    a = alpha / n_tests
    out: dict[str, Any] = {'runs': n_runs, 'duration_s': float(duration_s),
                           'checkpoints_s': [float(c) for c in checkpoints_s], 'alpha': alpha,
                           'nees': {}, 'nis': {}}
    inside = True
    for name, idx in BLOCKS.items():
        d = len(idx)
        lo = stats.chi2.ppf(a / 2, d * n_runs) / n_runs
        hi = stats.chi2.ppf(1 - a / 2, d * n_runs) / n_runs
        means = [float(np.mean([r.nees[c][name] for r in recorders])) for c in checkpoints_ns]
        ok = [bool(lo <= m <= hi) for m in means]
        inside &= all(ok)
        out['nees'][name] = {'dof': d, 'mean': means, 'bounds': [float(lo), float(hi)], 'inside': ok}
    for topic, d in NIS_DOF.items():
        values = np.concatenate([r.nis[topic] for r in recorders])
        n = int(values.size)
        lo = stats.chi2.ppf(a / 2, d * n) / n
        hi = stats.chi2.ppf(1 - a / 2, d * n) / n
        q99 = stats.chi2.ppf(0.99, d)
        above = int(np.count_nonzero(values > q99))
        b_lo, b_hi = stats.binom.ppf(a / 2, n, 0.01) / n, stats.binom.ppf(1 - a / 2, n, 0.01) / n
        mean = float(values.mean())
        ok_mean, ok_tail = bool(lo <= mean <= hi), bool(b_lo <= above / n <= b_hi)
        inside &= ok_mean and ok_tail
        out['nis'][topic] = {'dof': d, 'samples': n, 'mean': mean, 'bounds': [float(lo), float(hi)],
                             'mean_inside': ok_mean, 'fraction_above_p99': above / n,
                             'fraction_bounds': [float(b_lo), float(b_hi)], 'fraction_inside': ok_tail}
    out['inside'] = bool(inside)
    return out


def markdown(result: dict[str, Any]) -> str:
    """The result as markdown tables."""
    cps = result['checkpoints_s']
    head = '| block (dof) | ' + ' | '.join(f'{c:.0f} s' for c in cps) + ' | bounds |'
    lines = [head, '|---' * (len(cps) + 2) + '|']
    for name, r in result['nees'].items():
        cells = ' | '.join(f"{m:.2f}" + ('' if ok else ' ✗') for m, ok in zip(r['mean'], r['inside']))
        lines.append(f"| {name} ({r['dof']}) | {cells} | [{r['bounds'][0]:.2f}, {r['bounds'][1]:.2f}] |")
    lines += ['', '| sensor (dof) | samples | mean NIS | bounds | fraction > χ² 99 % | bounds |',
              '|---|---|---|---|---|---|']
    for topic, r in result['nis'].items():
        lines.append(f"| {topic} ({r['dof']}) | {r['samples']} | {r['mean']:.4f}{'' if r['mean_inside'] else ' ✗'} | "
                     f"[{r['bounds'][0]:.4f}, {r['bounds'][1]:.4f}] | {r['fraction_above_p99']:.4f}"
                     f"{'' if r['fraction_inside'] else ' ✗'} | [{r['fraction_bounds'][0]:.4f}, "
                     f"{r['fraction_bounds'][1]:.4f}] |")
    return '\n'.join(lines)
