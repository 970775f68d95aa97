"""Estimator: statistical consistency (NEES within χ² bounds over many simulated runs, with late,
jittered time tags and burns with execution errors), lateral acceleration convergence, gating of
bad inputs, burn handling, restore and determinism. The simulated data is generated here with the
test's own random generator: constant acceleration, 1 Hz samples delivered one tick late."""
import json
import math

import numpy as np
import pytest
from scipy import stats

from starshade_gnc.config import ESTIMATOR_PARAMS, EstimatorConfig
from starshade_gnc.estimator import Estimator
from starshade_msgs_py.diagnostics import DiagMessage
from starshade_msgs_py.params import ParameterError, validate
from starshade_msgs_py.types import NS_PER_S, DeltaVCommand, Level, RangeMeasurement, ShearMeasurement, StateEstimate

D = 38.8e6
SHEAR_SIGMA = 0.1          # 0.3 m 3σ
RANGE_SIGMA = 500.0 / 3.0
LAT_ACCEL = 15.2e-6
LON_ACCEL = 11e-6


def config(**overrides) -> EstimatorConfig:
    return EstimatorConfig.from_params(validate(ESTIMATOR_PARAMS, overrides))


class Truth:
    """Constant-acceleration relative motion with impulsive burns (continuous time, seconds)."""

    def __init__(self, rng):
        ang = rng.uniform(0, 2 * np.pi)
        self.a = np.array([LAT_ACCEL * math.cos(ang), LAT_ACCEL * math.sin(ang), LON_ACCEL])
        self.p0 = np.array([*rng.normal(0, 0.7 / 3, 2), D + rng.normal(0, 50e3)])
        self.v0 = np.array([*rng.normal(0, 7.5e-3 / 3, 2), rng.normal(0, 0.2 / 3)])
        self.burns: list[tuple[float, np.ndarray]] = []   # (time, realised Δv)

    def state(self, t: float) -> np.ndarray:
        p = self.p0 + self.v0 * t + 0.5 * self.a * t * t
        v = self.v0 + self.a * t
        for tb, dv in self.burns:
            if tb <= t:
                p = p + dv * (t - tb)
                v = v + dv
        return np.concatenate([p, v, self.a])


def initial_estimate(truth: Truth, rng, cfg_params=None):
    """Initial estimate = truth + an error drawn from the configured initial covariance."""
    base = config()
    err = rng.multivariate_normal(np.zeros(9), base.initial_covariance)
    x0 = truth.state(0.0) + err
    params = {'initial.position_m': x0[0:3].tolist(), 'initial.velocity_mps': x0[3:6].tolist(),
              'initial.acceleration_mps2': x0[6:9].tolist(), **(cfg_params or {})}
    return Estimator(config(**params))


def nees(est: StateEstimate, x_true: np.ndarray) -> float:
    x = np.concatenate([est.position, est.velocity, est.acceleration])
    e = x - x_true
    # Scale to a correlation matrix first: the covariance spans ~1e-15 .. 1e4.
    d = np.sqrt(np.diag(est.covariance))
    C = est.covariance / np.outer(d, d)
    es = e / d
    return float(es @ np.linalg.solve(C, es))


def run(rng, n_ticks, burn_ticks=(), range_offset_s=-0.37, record=(), dv_scale=None, params=None):
    """One simulated run; returns {tick: (estimate, true state)} for the ticks in `record`, and
    the estimator. Shear samples are taken at k − 1 + jitter and delivered at tick k tagged k − 1
    (1 ms σ sample-time noise unknown to the filter); range samples likewise, offset in time.
    Burns realise dv_scale × the command (drawn per run from the mass-knowledge error unless
    given) plus per-burn execution errors."""
    truth = Truth(rng)
    est = initial_estimate(truth, rng, params)
    cfg = est.config
    if dv_scale is None:
        dv_scale = 1.0 + rng.normal(0, cfg.mass_fraction_sigma)
    out = {}
    previous_cmd = None
    burn_set = set(burn_ticks)
    for k in range(1, n_ticks + 1):
        t_ns = k * NS_PER_S
        ts = k - 1.0
        tr = k - 1.0 + range_offset_s
        xs = truth.state(ts + rng.normal(0, 1e-3))
        xr = truth.state(tr + rng.normal(0, 1e-3))
        shear = ShearMeasurement(int(round(ts * NS_PER_S)), xs[:2] + rng.normal(0, SHEAR_SIGMA, 2),
                                 np.eye(2) * SHEAR_SIGMA ** 2)
        rng_m = RangeMeasurement(int(round(tr * NS_PER_S)), float(xr[2] + rng.normal(0, RANGE_SIGMA)),
                                 RANGE_SIGMA ** 2)
        e, diags = est.step(t_ns, shear, rng_m, previous_cmd)
        assert not [d for d in diags if d.level >= Level.WARN], diags
        previous_cmd = None
        if k in burn_set:
            dv = np.array([*rng.normal(0, 8e-3, 2), rng.normal(0, 2e-3)])
            cmd = DeltaVCommand(t_ns, dv)
            previous_cmd = cmd
            # Execution errors drawn from the filter's own burn error model (1σ values).
            u = dv / np.linalg.norm(dv)
            perp = rng.normal(0, math.hypot(cfg.angle_sigma_rad, cfg.attitude_hold_sigma_rad), 3)
            perp -= (perp @ u) * u
            real = dv * (dv_scale + rng.normal(0, cfg.magnitude_sigma)) + np.linalg.norm(dv) * perp
            truth.burns.append((k + cfg.command_delay_s + rng.normal(0, 0.05 / 3), real))
        if k in record:
            out[k] = (e, truth.state(float(k)))
    return out, est


def chi2_bounds(dof: int, runs: int, p: float = 0.005):
    return stats.chi2.ppf(p, dof * runs) / runs, stats.chi2.ppf(1 - p, dof * runs) / runs


# ----------------------------------------------------------------------------- consistency

def test_nees_within_chi2_bounds():
    rng = np.random.default_rng(20251212)
    runs, checks = 40, (30, 120, 300, 600)
    values = {c: [] for c in checks}
    for _ in range(runs):
        out, _ = run(rng, 600, record=checks)
        for c in checks:
            values[c].append(nees(*out[c]))
    lo, hi = chi2_bounds(9, runs)
    for c in checks:
        m = float(np.mean(values[c]))
        assert lo <= m <= hi, (c, m, lo, hi)


@pytest.mark.parametrize('scale_state', [False, True])
def test_nees_with_burns(scale_state):
    """Burns every 150 s with execution errors and a per-run mass error: the burn process noise
    (the seeds' 9-state filter) or the Δv-scale state (`estimate_delta_v_scale`) keeps the filter
    consistent right after the burns and later."""
    rng = np.random.default_rng(4242)
    runs = 40
    burns = (100, 250, 400)
    checks = (102, 110, 160, 252, 300, 402, 500)
    values = {c: [] for c in checks}
    for _ in range(runs):
        out, est = run(rng, 500, burn_ticks=burns, record=checks,
                       params={'estimate_delta_v_scale': scale_state})
        assert est.n_states == 9 + scale_state
        assert est.skipped_during_burn >= len(burns)
        for c in checks:
            values[c].append(nees(*out[c]))
    lo, hi = chi2_bounds(9, runs)
    for c in checks:
        m = float(np.mean(values[c]))
        assert lo <= m <= hi, (c, m, lo, hi)


def test_delta_v_scale_is_learnt():
    """Burns that realise 3 % more than commanded (a ~40 kg mass error): the filter's Δv scale
    converges to it, within its own uncertainty, which shrinks with every burn."""
    rng = np.random.default_rng(31)
    burns = tuple(range(100, 3000, 300))
    # No controller here: the starshade drifts tens of metres, so the plausibility bound is opened.
    _, est = run(rng, 3000, burn_ticks=burns, dv_scale=1.03,
                 params={'gate.max_shear_m': 1e4, 'estimate_delta_v_scale': True})
    k, sig = est.dv_scale
    assert sig < 0.5 * est.config.mass_fraction_sigma
    assert abs(k - 1.03) < 3.0 * sig, (k, sig)


def test_lateral_acceleration_converges_within_10_minutes():
    """0.3 m 3σ shear noise, 500 m 3σ range: at 600 s the lateral acceleration error is below
    0.5 µm/s² (RMS over runs of the error norm, and in ≥ 90 % of the runs)."""
    rng = np.random.default_rng(99)
    errs, sig = [], []
    for _ in range(40):
        out, _ = run(rng, 600, record=(600,))
        e, x = out[600]
        errs.append(np.linalg.norm(e.acceleration[:2] - x[6:8]))
        sig.append(math.sqrt(e.covariance[6, 6] + e.covariance[7, 7]))
    errs = np.array(errs)
    rms = float(np.sqrt(np.mean(errs ** 2)))
    print(f'lateral accel error at 600 s: RMS {rms * 1e6:.3f} µm/s², filter 1σ (norm) '
          f'{np.mean(sig) * 1e6:.3f} µm/s², fraction < 0.5 µm/s²: {np.mean(errs < 0.5e-6):.2f}')
    assert rms < 0.5e-6
    assert np.mean(errs < 0.5e-6) >= 0.9


# ----------------------------------------------------------------------------- gating

def good_shear(k, offset=(0.0, 0.0)):
    return ShearMeasurement((k - 1) * NS_PER_S, np.array(offset, dtype=float), np.eye(2) * SHEAR_SIGMA ** 2)


def good_range(k):
    return RangeMeasurement((k - 1) * NS_PER_S, D, RANGE_SIGMA ** 2)


def estimator_at_rest():
    return Estimator(config(**{'initial.position_m': [0.0, 0.0, D]}))


def assert_finite(e: StateEstimate):
    assert np.isfinite(e.position).all() and np.isfinite(e.velocity).all()
    assert np.isfinite(e.acceleration).all() and np.isfinite(e.covariance).all()


@pytest.mark.parametrize('bad_shear, bad_range, reason', [
    (ShearMeasurement(0, np.array([np.nan, 0.0]), np.eye(2) * 0.01), None, 'non-finite'),
    (ShearMeasurement(0, np.array([np.inf, 0.0]), np.eye(2) * 0.01), None, 'non-finite'),
    (ShearMeasurement(0, np.array([0.0, 0.0]), np.full((2, 2), np.nan)), None, 'non-finite'),
    (ShearMeasurement(0, np.array([1e30, 0.0]), np.eye(2) * 0.01), None, 'absurd value'),
    (ShearMeasurement(0, np.array([0.0, 0.0]), -np.eye(2) * 0.01), None, 'covariance not positive definite'),
    (ShearMeasurement(0, np.array([0.0, 0.0]), np.eye(2) * 1e30), None, 'covariance implausibly large'),
    (ShearMeasurement(0, np.array([0.0, 0.0]), np.array([[4.0, 3.0], [3.0, 1.0]]) * 0.01), None,
     'covariance not positive definite'),      # positive diagonal, determinant 4 − 9 < 0
    (None, RangeMeasurement(0, np.nan, RANGE_SIGMA ** 2), 'non-finite'),
    (None, RangeMeasurement(0, np.inf, RANGE_SIGMA ** 2), 'non-finite'),
    (None, RangeMeasurement(0, 1e30, RANGE_SIGMA ** 2), 'absurd value'),
    (None, RangeMeasurement(0, -5.0, RANGE_SIGMA ** 2), 'absurd value'),
    (None, RangeMeasurement(0, D, 0.0), 'covariance not positive definite'),
    (ShearMeasurement(0, np.array([3.0, 0.0]), np.eye(2) * 0.01), None, 'innovation gate'),
    (None, RangeMeasurement(0, D + 20e3, RANGE_SIGMA ** 2), 'innovation gate'),
])
def test_bad_samples_rejected(bad_shear, bad_range, reason):
    """A bad sample is rejected with a WARN diagnostic naming the reason, and the estimate is
    exactly what it would have been without it."""
    est, ref = estimator_at_rest(), estimator_at_rest()
    for k in range(1, 21):
        est.step(k * NS_PER_S, good_shear(k), good_range(k), None)
        ref.step(k * NS_PER_S, good_shear(k), good_range(k), None)
    k = 21
    if bad_shear is not None:
        bad_shear.stamp_ns = (k - 1) * NS_PER_S
    if bad_range is not None:
        bad_range.stamp_ns = (k - 1) * NS_PER_S
    e, diags = est.step(k * NS_PER_S, bad_shear or good_shear(k), bad_range or good_range(k), None)
    r, _ = ref.step(k * NS_PER_S, None if bad_shear else good_shear(k), None if bad_range else good_range(k),
                    None)
    (d,) = diags
    topic = '/sensors/shear' if bad_shear is not None else '/sensors/range'
    assert d.level == Level.WARN and d.name == 'estimator'
    assert d.message.startswith(f'rejected {topic}: {reason}')
    assert d.values['topic'] == topic and d.values['reason'].startswith(reason)
    assert d.values['rejected_total'] == '1'
    assert_finite(e)
    assert np.array_equal(e.position, r.position) and np.array_equal(e.covariance, r.covariance)


def test_time_tag_rejections():
    est = estimator_at_rest()
    for k in range(1, 31):
        est.step(k * NS_PER_S, good_shear(k), good_range(k), None)
    k = 31

    def reasons(shear):
        _, diags = est.step(k * NS_PER_S, shear, None, None)
        return [d.values['reason'] for d in diags]

    # The sample of tick 30 again: duplicate.
    assert reasons(good_shear(30)) == ['duplicate time tag']
    # Far in the past: stale.
    old = good_shear(k)
    old.stamp_ns = (k - 60) * NS_PER_S
    assert reasons(old) == ['stale time tag']
    # After the current tick: future.
    fut = good_shear(k)
    fut.stamp_ns = (k + 1) * NS_PER_S
    assert reasons(fut) == ['time tag in the future']
    # Older than the last one from this sensor, within max age: out of order.
    ooo = good_shear(k)
    ooo.stamp_ns = (k - 5) * NS_PER_S
    assert reasons(ooo) == ['out-of-order time tag']
    # The filter time moves on with a shear sample tagged 30 s; a range sample tagged 29.5 s is then
    # newer than the last range tag but older than the filter time beyond the tolerance.
    est.step(k * NS_PER_S, good_shear(k), None, None)
    late = good_range(k)
    late.stamp_ns = (k - 1) * NS_PER_S - 500_000_000
    _, diags = est.step(k * NS_PER_S, None, late, None)
    assert [d.values['reason'] for d in diags] == ['older than filter time']
    # One tagged 0.1 s before the filter time is within tolerance and used.
    near = good_range(k)
    near.stamp_ns = (k - 1) * NS_PER_S - 100_000_000
    n0 = est.updates['/sensors/range']
    _, diags = est.step(k * NS_PER_S, None, near, None)
    assert diags == [] and est.updates['/sensors/range'] == n0 + 1
    assert est.rejected['/sensors/shear'] == 4


def test_tag_a_little_ahead_of_the_tick_is_processed_at_the_tick():
    """A positive tag bias can put a tag up to ~0.1 s after the tick that delivers it: within
    `gate.future_tolerance_s` it is used exactly as a sample tagged at the tick."""
    a, b = estimator_at_rest(), estimator_at_rest()
    for k in range(1, 21):
        a.step(k * NS_PER_S, good_shear(k), good_range(k), None)
        b.step(k * NS_PER_S, good_shear(k), good_range(k), None)
    ahead, at_tick = good_shear(21, (0.05, 0.0)), good_shear(21, (0.05, 0.0))
    ahead.stamp_ns = 21 * NS_PER_S + 100_000_000
    at_tick.stamp_ns = 21 * NS_PER_S
    ea, da = a.step(21 * NS_PER_S, ahead, None, None)
    eb, _ = b.step(21 * NS_PER_S, at_tick, None, None)
    assert da == [] and a.updates['/sensors/shear'] == 21
    assert np.array_equal(ea.position, eb.position) and np.array_equal(ea.covariance, eb.covariance)


def test_sensor_delay_compensation_subtracts_the_calibrated_delay():
    """`sensor_delay_compensation` (beyond the seeds): samples tagged 1 s late are processed
    exactly as the same samples tagged at their true instants by the seeds' filter."""
    rng = np.random.default_rng(3)
    seeds_filter = estimator_at_rest()
    compensating = Estimator(config(**{'initial.position_m': [0.0, 0.0, D],
                                       'sensor_delay_compensation.enabled': True}))
    assert not seeds_filter.config.compensate_sensor_delay
    for k in range(1, 200):
        shear, rng_m = good_shear(k, rng.normal(0, SHEAR_SIGMA, 2)), good_range(k)
        late_shear = ShearMeasurement(shear.stamp_ns + NS_PER_S, shear.shear, shear.covariance)
        late_range = RangeMeasurement(rng_m.stamp_ns + NS_PER_S, rng_m.range_m, rng_m.variance)
        burn = DeltaVCommand((k - 1) * NS_PER_S, np.array([2e-3, 0.0, 0.0])) if k == 100 else None
        e1, d1 = seeds_filter.step(k * NS_PER_S, shear, rng_m, burn)
        e2, d2 = compensating.step(k * NS_PER_S, late_shear, late_range, burn)
        assert d1 == d2 and all(d.message == DiagMessage.STATE for d in d1)   # its state events alone
        assert np.array_equal(e1.position, e2.position) and np.array_equal(e1.covariance, e2.covariance)


def test_never_outputs_nan_under_garbage():
    rng = np.random.default_rng(5)
    est = estimator_at_rest()
    garbage = [np.nan, np.inf, -np.inf, 1e30, -1e30, 0.0, 1e-300]
    for k in range(1, 400):
        if rng.uniform() < 0.5:
            sh = ShearMeasurement(int((k - 1 + rng.normal(0, 3)) * NS_PER_S),
                                  np.array(rng.choice(garbage, 2)), np.where(np.eye(2, dtype=bool), rng.choice(garbage), 0.0))
        else:
            sh = good_shear(k, rng.normal(0, SHEAR_SIGMA, 2))
        rg = RangeMeasurement(int((k - 1) * NS_PER_S), float(rng.choice(garbage)), float(rng.choice(garbage))) \
            if rng.uniform() < 0.5 else good_range(k)
        burn = DeltaVCommand((k - 1) * NS_PER_S, np.array(rng.choice(garbage, 3))) if rng.uniform() < 0.05 else None
        e, _ = est.step(k * NS_PER_S, sh, rg, burn)
        assert_finite(e)
        assert np.all(np.linalg.eigvalsh(e.covariance / np.sqrt(np.outer(np.diag(e.covariance),
                                                                       np.diag(e.covariance)))) > -1e-9)
    assert np.linalg.norm(e.position[:2]) < 0.5


def test_gate_reopens_when_the_filter_is_wrong():
    """A filter restored from a bad estimate (3 m off, 3 cm σ) rejects the truth `reopen_after` − 1
    times, then resets the lateral axes, accepts the sample and locks on."""
    est = Estimator(config(**{'gate.reopen_after': 5}))
    cov = np.diag([0.03 ** 2] * 2 + [100.0 ** 2] + [1e-10] * 2 + [1e-4] + [1e-14] * 3)
    est.restore(StateEstimate(0, np.array([3.0, 0.0, D]), np.zeros(3), np.zeros(3), cov))
    rejected, reopened = 0, 0
    for k in range(1, 60):
        e, diags = est.step(k * NS_PER_S, good_shear(k, rng_offsets[k]), good_range(k), None)
        rejected += sum('innovation gate' in d.message for d in diags)
        reopened += sum('gate reopened' in d.message for d in diags)
    assert rejected == 4 and reopened == 1
    assert abs(e.position[0]) < 0.1
    assert_finite(e)


rng_offsets = np.random.default_rng(17).normal(0, SHEAR_SIGMA, (60, 2))


# ----------------------------------------------------------------------------- burns

def test_burn_applied_and_measurements_inside_window_skipped():
    est = estimator_at_rest()
    for k in range(1, 101):
        est.step(k * NS_PER_S, good_shear(k), good_range(k), None)
    dv = np.array([5e-3, -2e-3, 1e-3])
    cmd = DeltaVCommand(100 * NS_PER_S, dv)        # commanded at tick 100, thrust from t = 101 s
    before, _ = est.step(100 * NS_PER_S, None, None, None)
    e101, _ = est.step(101 * NS_PER_S, good_shear(101), good_range(101), cmd)
    # At the thrust start the estimate is still the pre-burn state, like the truth.
    assert np.allclose(e101.velocity, before.velocity, atol=2e-5)
    # The next samples are tagged 101 s: inside the burn window. Even a wild (but plausible) one
    # is not used. The estimate now includes the commanded Δv and its extra velocity variance.
    n_upd = dict(est.updates)
    skipped = est.skipped_during_burn
    e102, diags = est.step(102 * NS_PER_S, good_shear(102, (0.5, 0.5)), good_range(102), None)
    assert diags == [] and est.updates == n_upd and est.skipped_during_burn == skipped + 2
    assert np.allclose(e102.velocity - e101.velocity, dv, atol=2e-5)
    assert e102.covariance[3, 3] > e101.covariance[3, 3] + (0.01 * 5e-3) ** 2
    # The ones tagged 102 s are after the window and are used.
    est.step(103 * NS_PER_S, good_shear(103), good_range(103), None)
    assert est.updates['/sensors/shear'] == n_upd['/sensors/shear'] + 1


def test_burn_given_once_applied_once_and_implausible_rejected():
    est = estimator_at_rest()
    for k in range(1, 11):
        est.step(k * NS_PER_S, None, None, None)
    cmd = DeltaVCommand(10 * NS_PER_S, np.array([1e-3, 0.0, 0.0]))
    est.step(11 * NS_PER_S, None, None, cmd)
    e1, _ = est.step(12 * NS_PER_S, None, None, cmd)       # the same command again
    e2, _ = est.step(13 * NS_PER_S, None, None, None)
    assert e1.velocity[0] == pytest.approx(1e-3, abs=1e-12)
    assert e2.velocity[0] == pytest.approx(e1.velocity[0], abs=1e-12)
    huge = DeltaVCommand(12 * NS_PER_S, np.array([5.0, 0.0, 0.0]))
    e3, diags = est.step(14 * NS_PER_S, None, None, huge)
    assert diags[0].message.startswith('rejected /gnc/delta_v_cmd: implausible')
    assert e3.velocity[0] == pytest.approx(e2.velocity[0], abs=1e-12)
    nan = DeltaVCommand(13 * NS_PER_S, np.array([np.nan, 0.0, 0.0]))
    e4, diags = est.step(15 * NS_PER_S, None, None, nan)
    assert diags[0].values['reason'] == 'non-finite'
    assert_finite(e4)


# ----------------------------------------------------------------------------- restore, determinism

def test_restore_continues_seamlessly():
    rng = np.random.default_rng(8)
    truth = Truth(rng)
    est = initial_estimate(truth, rng)
    e = None
    for k in range(1, 301):
        x = truth.state(k - 1.0)
        e, _ = est.step(k * NS_PER_S, ShearMeasurement((k - 1) * NS_PER_S, x[:2] + rng.normal(0, 0.1, 2),
                                                       np.eye(2) * 0.01),
                        RangeMeasurement((k - 1) * NS_PER_S, float(x[2] + rng.normal(0, RANGE_SIGMA)),
                                         RANGE_SIGMA ** 2), None)
        if k == 200:
            saved = e
    fresh = Estimator(est.config)
    # What a restarted node can read back from /gnc/estimate + /gnc/accel_estimate: the diagonal
    # blocks of the covariance only (no position-velocity-acceleration cross terms).
    blocks = np.zeros((9, 9))
    for i in range(3):
        blocks[3 * i:3 * i + 3, 3 * i:3 * i + 3] = saved.covariance[3 * i:3 * i + 3, 3 * i:3 * i + 3]
    fresh.restore(StateEstimate(saved.stamp_ns, saved.position, saved.velocity, saved.acceleration, blocks))
    for k in range(201, 301):
        x = truth.state(k - 1.0)
        r, diags = fresh.step(k * NS_PER_S, ShearMeasurement((k - 1) * NS_PER_S, x[:2] + rng.normal(0, 0.1, 2),
                                                             np.eye(2) * 0.01),
                              RangeMeasurement((k - 1) * NS_PER_S, float(x[2] + rng.normal(0, RANGE_SIGMA)),
                                               RANGE_SIGMA ** 2), None)
        assert [d.message for d in diags] in ([], [DiagMessage.STATE])
    assert np.linalg.norm(r.position[:2] - truth.state(300.0)[:2]) < 0.1
    assert nees(r, truth.state(300.0)) < stats.chi2.ppf(0.999, 9)
    with pytest.raises(ValueError):
        fresh.restore(StateEstimate(0, np.full(3, np.nan), np.zeros(3), np.zeros(3), np.eye(9)))


def test_deterministic():
    outs = []
    for _ in range(2):
        rng = np.random.default_rng(1)
        out, _ = run(rng, 200, burn_ticks=(50,), record=(200,))
        outs.append(out[200][0])
    assert np.array_equal(outs[0].position, outs[1].position)
    assert np.array_equal(outs[0].covariance, outs[1].covariance)


def test_cross_field_checks():
    with pytest.raises(ParameterError) as e:
        config(**{'gate.min_range_m': 3e8})
    assert e.value.key == 'gate.min_range_m'


def _scale_run(seed: int = 11):
    """A Δv-scale filter over 300 ticks of measurements with burns at 60 and 150 s realised 3 %
    long (a mass error), the inputs of every tick, and its published estimate, `state` event
    values and full (x, P) by tick."""
    rng = np.random.default_rng(seed)
    truth = Truth(rng)
    dv = np.array([0.05, -0.02, 0.0])
    truth.burns = [(61.0, 1.03 * dv), (151.0, -1.03 * dv)]
    est = initial_estimate(truth, rng, {'estimate_delta_v_scale': True})
    inputs, published, states, full = {}, {}, {}, {}
    for k in range(1, 301):
        x = truth.state(k - 1.0)
        burn = DeltaVCommand((k - 1) * NS_PER_S, dv if k == 61 else -dv) if k in (61, 151) else None
        inputs[k] = (ShearMeasurement((k - 1) * NS_PER_S, x[:2] + rng.normal(0, SHEAR_SIGMA, 2), np.eye(2) * SHEAR_SIGMA ** 2),
                     RangeMeasurement((k - 1) * NS_PER_S, float(x[2] + rng.normal(0, RANGE_SIGMA)), RANGE_SIGMA ** 2), burn)
        published[k], diags = est.step(k * NS_PER_S, *inputs[k])
        for d in diags:
            if d.message == DiagMessage.STATE:
                states[k] = d.values
        full[k] = est._output(k * NS_PER_S)      # the lived filter's whole state, to compare
    return est, inputs, published, states, full


def _blocks(e: StateEstimate) -> StateEstimate:
    """What /gnc/estimate + /gnc/accel_estimate carry: the covariance's diagonal blocks."""
    blocks = np.zeros((9, 9))
    for i in range(3):
        blocks[3 * i:3 * i + 3, 3 * i:3 * i + 3] = e.covariance[3 * i:3 * i + 3, 3 * i:3 * i + 3]
    return StateEstimate(e.stamp_ns, e.position, e.velocity, e.acceleration, blocks)


def test_restore_from_a_state_event_of_the_same_tick_is_the_filter_that_lived():
    lived, inputs, published, states, _ = _scale_run()
    assert sorted(states) == [60, 120, 180, 240, 300]
    fresh = Estimator(lived.config)
    fresh.restore(_blocks(published[240]), states[240])
    for k in range(241, 301):
        e, _ = fresh.step(k * NS_PER_S, *inputs[k])
        ref = published[k]
        assert np.array_equal(e.position, ref.position) and np.array_equal(e.velocity, ref.velocity)
        # The lived filter's own state sits at its last tag, the event's at the tick: the same
        # covariance to rounding (a correlation-scaled difference of ~2e-16 measured).
        scale = np.sqrt(np.outer(np.diag(ref.covariance), np.diag(ref.covariance)))
        assert np.max(np.abs(e.covariance - ref.covariance) / scale) < 1e-12
    assert fresh.dv_scale == lived.dv_scale


@pytest.mark.parametrize('tick, state_tick', [(200, 180), (260, 240)])
def test_restore_from_an_older_state_event_keeps_the_scale_and_the_correlations(tick, state_tick):
    lived, inputs, published, states, full = _scale_run()
    x_lived, P_lived = full[tick]
    sd_lived = np.sqrt(np.diag(P_lived))
    restored, blocks_only = Estimator(lived.config), Estimator(lived.config)
    restored.restore(_blocks(published[tick]), states[state_tick])
    blocks_only.restore(_blocks(published[tick]))
    np.linalg.cholesky(restored.P)
    # The scale as it was at the state event: a per-run bias, it moved by less than its 1σ since
    # (measured 0.6σ 50 s after a burn, 0.05σ later); without the state event a restart falls
    # back to the prior, k = 1, more than 3σ away.
    assert abs(restored.x[9] - x_lived[9]) < sd_lived[9] < abs(blocks_only.x[9] - x_lived[9]) / 3
    assert np.allclose(np.sqrt(np.diag(restored.P))[:9], sd_lived[:9], rtol=1e-12)    # as published

    def corr_error(P):
        sd = np.sqrt(np.diag(P))
        return np.max(np.abs(P / np.outer(sd, sd) - P_lived / np.outer(sd_lived, sd_lived)))
    # The cross-covariances from the state event's correlations: an error of at most half the
    # published blocks' alone (which miss e.g. the position-velocity correlation of ≈ 0.8–0.9).
    assert corr_error(restored.P) < 0.5 * corr_error(blocks_only.P)


def test_a_state_event_of_another_filter_is_refused():
    lived, _, published, states, _ = _scale_run()
    nine = Estimator(config())
    with pytest.raises(ValueError, match='does not fit'):
        nine.restore(_blocks(published[200]), states[180])
    with pytest.raises(ValueError, match='does not fit'):
        Estimator(lived.config).restore(_blocks(published[150]), states[180])     # a state newer than the estimate


def test_restore_refuses_a_non_finite_or_misshapen_state_and_names_why():
    """`restore` raises ValueError naming the fault for a non-finite estimate, a state event
    whose x or covariance is not finite (either alone suffices), and a state whose x has the
    wrong length even if its covariance fits; and the `state` events it restores from are the
    estimator's own, OK, stamped at their tick (every 60 s)."""
    lived, _, published, states, _ = _scale_run()
    for k, values in states.items():
        assert k % 60 == 0 and int(values['stamp_ns']) == k * NS_PER_S
    good = states[180]
    x = json.loads(good['x'])
    cov = json.loads(good['covariance'])
    cases = [({**good, 'x': json.dumps([*x[:-1], float('nan')])}, r'^cannot restore from a non-finite state$'),
             ({**good, 'covariance': json.dumps([float('inf'), *cov[1:]])}, r'^cannot restore from a non-finite state$'),
             ({**good, 'x': json.dumps(x[:-1])}, r'^a state of 9 values at .* does not fit a 10-state filter')]
    for state, reason in cases:
        with pytest.raises(ValueError, match=reason):
            Estimator(lived.config).restore(_blocks(published[200]), state)
    e = _blocks(published[200])
    e.position[0] = np.nan
    with pytest.raises(ValueError, match=r'^cannot restore from a non-finite estimate$'):
        Estimator(lived.config).restore(e)


def test_state_events_are_stamped_ok_events_of_the_estimator():
    """The periodic `state` event is an OK diagnostic of the estimator stamped with its tick."""
    est = estimator_at_rest()
    for k in range(1, 61):
        _, diags = est.step(k * NS_PER_S, good_shear(k), good_range(k), None)
    (d,) = [d for d in diags if d.message == DiagMessage.STATE]
    assert (d.stamp_ns, d.level, d.name) == (60 * NS_PER_S, Level.OK, 'estimator')


def test_an_asymmetric_shear_covariance_is_used_symmetrised():
    """A shear covariance given slightly asymmetric is used as ½(C + Cᵀ): the estimates equal, to
    the bit, those of a filter given the symmetric one."""
    sym, asym = estimator_at_rest(), estimator_at_rest()
    # Powers of two (σ ≈ 0.09, 0.06 m), so that C + skew and back are exact in binary.
    C = np.array([[2.0 ** -7, 2.0 ** -9], [2.0 ** -9, 2.0 ** -8]])
    skew = np.array([[0.0, 2.0 ** -10], [-2.0 ** -10, 0.0]])
    for k in range(1, 11):
        z = np.array([0.01 * k, -0.02])
        a, _ = sym.step(k * NS_PER_S, ShearMeasurement((k - 1) * NS_PER_S, z, C), good_range(k), None)
        b, _ = asym.step(k * NS_PER_S, ShearMeasurement((k - 1) * NS_PER_S, z, C + skew), good_range(k), None)
        assert np.array_equal(a.position, b.position) and np.array_equal(a.covariance, b.covariance)


def test_restore_from_a_state_event_a_tick_older_keeps_the_published_blocks():
    """Restored from the state event of the tick before, whose correlations still fit the
    estimate's (the combined covariance is positive definite, so no fallback), the diagonal
    blocks the estimate publishes are kept as published, to the bit (restore's contract), and the
    whole covariance is symmetric."""
    lived, _, published, states, _ = _scale_run()
    restored = Estimator(lived.config)
    restored.restore(_blocks(published[181]), states[180])
    np.linalg.cholesky(restored.P)
    assert np.array_equal(restored.P, restored.P.T)
    for i in range(3):
        b = slice(3 * i, 3 * i + 3)
        assert np.array_equal(restored.P[b, b], published[181].covariance[b, b])
