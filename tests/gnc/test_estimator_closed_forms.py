"""Estimator, one step at a time against closed forms: the transition and process noise against
Van Loan's matrix exponential (a second method), one Kalman update against the textbook Joseph
form, a burn's effect on the mean and covariance against its linearisation, the gate's axis reset,
the first step's move back to an earlier tag, restore and the diagnostics' counters. Every sample
here is tagged at its tick, so the published estimate is the filter state itself. Unit-level:
milliseconds each."""
import dataclasses
import math

import numpy as np
import pytest
from scipy.linalg import expm

from starshade_gnc.config import ESTIMATOR_PARAMS, EstimatorConfig
from starshade_gnc.estimator import Estimator, transition
from starshade_msgs_py.params import validate
from starshade_msgs_py.types import NS_PER_S, DeltaVCommand, Level, RangeMeasurement, ShearMeasurement, StateEstimate

D = 38.8e6
SHEAR_VAR = 0.1 ** 2
RANGE_VAR = (500.0 / 3.0) ** 2
# Relative tolerance of two double-precision evaluations of the same linear algebra (a few
# hundred flops on numbers spanning ~1e-15 .. 1e15 of the covariance): well above rounding, far
# below any modelling term a mutant could change (each is at least a fraction 1e-6 of its entry).
RTOL = 1e-9


def config(**overrides) -> EstimatorConfig:
    return EstimatorConfig.from_params(validate(ESTIMATOR_PARAMS, overrides))


def at_rest(**overrides) -> Estimator:
    return Estimator(config(**{'initial.position_m': [0.0, 0.0, D], **overrides}))


def shear_at(t_s: float, xy, var=SHEAR_VAR) -> ShearMeasurement:
    return ShearMeasurement(int(round(t_s * NS_PER_S)), np.asarray(xy, dtype=float), np.eye(2) * var)


def range_at(t_s: float, z, var=RANGE_VAR) -> RangeMeasurement:
    return RangeMeasurement(int(round(t_s * NS_PER_S)), float(z), var)


def state_of(e: StateEstimate) -> np.ndarray:
    return np.concatenate([e.position, e.velocity, e.acceleration])


def van_loan(dt: float, jerk_psd: float, vel_psd: float) -> tuple[np.ndarray, np.ndarray]:
    """F = exp(A dt) and Q = ∫₀^dt exp(A s) Qc exp(A s)ᵀ ds of the continuous model ṗ = v, v̇ = a + w,
    ȧ = j (white w, j of psd vel_psd, jerk_psd), by Van Loan's block matrix exponential."""
    A = np.kron(np.eye(3, k=1), np.eye(3))
    Qc = np.kron(np.diag([0.0, vel_psd, jerk_psd]), np.eye(3))
    M = np.zeros((18, 18))
    M[:9, :9], M[:9, 9:], M[9:, 9:] = -A * dt, Qc * dt, A.T * dt
    E = expm(M)
    F = E[9:, 9:].T
    return F, F @ E[:9, 9:]


def process_noise(dt: float, jerk_psd: float, vel_psd: float) -> np.ndarray:
    """Q by Van Loan at unit psds, scaled (Q is linear in them): the exponential's rounding is
    relative to its largest entry, so the filter's psds (1e-18, 1e-14) are not used in it directly."""
    return jerk_psd * van_loan(dt, 1.0, 0.0)[1] + vel_psd * van_loan(dt, 0.0, 1.0)[1]


def textbook_update(x, P, H, z, R):
    """Kalman update in Joseph form (a different formula from the filter's P − K H P)."""
    S = H @ P @ H.T + R
    K = P @ H.T @ np.linalg.inv(S)
    e = z - H @ x
    I_KH = np.eye(len(x)) - K @ H
    return x + K @ e, I_KH @ P @ I_KH.T + K @ R @ K.T, float(e @ np.linalg.solve(S, e))


def selector(axes, n=9) -> np.ndarray:
    H = np.zeros((len(axes), n))
    for row, axis in enumerate(axes):
        H[row, axis] = 1.0
    return H


@pytest.mark.parametrize('dt', [0.37, 1.0, 6.5])
def test_transition_equals_the_matrix_exponential_of_the_continuous_model(dt):
    """Both process noises at once, psds chosen so that neither term drowns the other."""
    j, w = 2.0, 0.7
    F, Q = transition(dt, j, w)
    F_ref, Q_ref = van_loan(dt, j, w)
    assert np.allclose(F, F_ref, rtol=RTOL, atol=1e-12)
    assert np.allclose(Q, Q_ref, rtol=RTOL, atol=1e-14 * float(np.abs(Q_ref).max()))
    # Backwards the transition is the exact inverse (the first step moves the state back with it).
    F_back, _ = transition(-dt, 0.0, 0.0)
    assert np.allclose(F_back @ F, np.eye(9), rtol=0.0, atol=1e-12)


def test_transition_with_the_delta_v_scale_holds_it_constant():
    F, Q = transition(2.0, 1e-3, 1e-2, n=10)
    F9, Q9 = transition(2.0, 1e-3, 1e-2)
    assert F.shape == Q.shape == (10, 10)
    assert np.array_equal(F[:9, :9], F9) and np.array_equal(Q[:9, :9], Q9)
    k_row = np.zeros(10)
    k_row[9] = 1.0
    assert np.array_equal(F[9], k_row) and np.array_equal(F[:, 9], k_row)
    assert not Q[9].any() and not Q[:, 9].any()


def basis_product_transition(dt, j, w):
    """The estimator's former F and Q: the coefficient vector
    c = [1, dt, ½dt², J·dt, J·dt², J·dt³, J·dt⁴, J·dt⁵, W·dt, W·dt², W·dt³] times a basis of the
    entries' coefficients, summed by numpy's matrix product."""
    basis = np.zeros((11, 2, 9, 9))
    for row, power in ((0, 0), (1, 1), (2, 2)):
        basis[row, 0] = np.kron(np.eye(3, k=power), np.eye(3))
    terms = [(3, (2, 2), 1.0), (4, (1, 2), 0.5), (5, (0, 2), 1 / 6), (5, (1, 1), 1 / 3),
             (6, (0, 1), 1 / 8), (7, (0, 0), 1 / 20), (8, (1, 1), 1.0), (9, (0, 1), 0.5), (10, (0, 0), 1 / 3)]
    for row, (a, b), coef in terms:
        block = np.zeros((3, 3))
        block[a, b] = block[b, a] = coef
        basis[row, 1] += np.kron(block, np.eye(3))
    dt2 = dt * dt
    dt3 = dt2 * dt
    c = np.array([1.0, dt, 0.5 * dt2, j * dt, j * dt2, j * dt3, j * dt2 * dt2, j * dt2 * dt3,
                  w * dt, w * dt2, w * dt3])
    return (c @ basis.reshape(11, -1)).reshape(2, 9, 9)


def test_transition_keeps_the_bits_of_the_basis_product_it_replaced():
    """The plain-float transition against the matrix product it replaced (which runs stored per-tick
    trajectories were made with): each entry of F is one coefficient, and each of Q the sum of at
    most two products in the same order, so the two agree to the bit, unless a BLAS fuses a
    multiply-add in a two-term entry (one rounding fewer): at most 1 unit in the last place then."""
    rng = np.random.default_rng(3)
    for dt in [*rng.uniform(-2.0, 2.0, 300), *rng.uniform(0.0, 0.01, 100), 1.0, 0.0]:
        F, Q = transition(float(dt), 1e-18, 1e-14)
        F_ref, Q_ref = basis_product_transition(float(dt), 1e-18, 1e-14)
        np.testing.assert_array_max_ulp(F, F_ref, maxulp=0)
        np.testing.assert_array_max_ulp(Q, Q_ref, maxulp=1)


def test_one_shear_and_one_range_update_are_the_textbook_kalman_update():
    """First step, both samples tagged at the tick: the estimate is the prior updated by the shear
    (2 axes) and then the range (1 axis), and `last_nis` holds each innovation's NIS."""
    cfg = config(**{'initial.position_m': [0.1, -0.2, D], 'initial.velocity_mps': [1e-4, 2e-4, 0.01]})
    est = Estimator(cfg)
    # Shear with unequal, correlated axes (the 2×2 inverse is written out in the filter).
    R_shear = np.array([[0.02, 0.006], [0.006, 0.01]])
    z_shear, z_range = np.array([0.25, -0.05]), D + 120.0
    e, diags = est.step(5 * NS_PER_S, ShearMeasurement(5 * NS_PER_S, z_shear, R_shear),
                        range_at(5.0, z_range), None)
    assert diags == []
    x, P = est.config.initial_position, est.config.initial_covariance
    x = np.concatenate([x, cfg.initial_velocity, cfg.initial_acceleration])
    x, P, nis_shear = textbook_update(x, P, selector([0, 1]), z_shear, R_shear)
    x, P, nis_range = textbook_update(x, P, selector([2]), np.array([z_range]), np.array([[RANGE_VAR]]))
    assert np.allclose(state_of(e), x, rtol=RTOL, atol=1e-12)
    assert np.allclose(e.covariance, P, rtol=RTOL, atol=1e-18)
    assert np.array_equal(e.covariance, e.covariance.T)
    assert est.last_nis['/sensors/shear'] == pytest.approx(nis_shear, rel=RTOL)
    assert est.last_nis['/sensors/range'] == pytest.approx(nis_range, rel=RTOL)
    assert est.updates == {'/sensors/shear': 1, '/sensors/range': 1}


def test_prediction_between_ticks_is_the_transition_with_process_noise():
    """Two ticks 1 s apart without samples: the second estimate is the first moved by F(1 s),
    with covariance F P Fᵀ + Q(1 s) (the filter's own psds)."""
    est = at_rest(**{'initial.velocity_mps': [1e-3, -2e-3, 0.05], 'initial.acceleration_mps2': [1e-6, 0, 0]})
    e1, _ = est.step(7 * NS_PER_S, None, None, None)
    e2, _ = est.step(8 * NS_PER_S, None, None, None)
    F, _ = van_loan(1.0, 0.0, 0.0)
    Q = process_noise(1.0, est.config.jerk_psd, est.config.velocity_psd)
    assert np.allclose(state_of(e2), F @ state_of(e1), rtol=RTOL, atol=1e-15)
    assert np.allclose(e2.covariance, F @ e1.covariance @ F.T + Q, rtol=RTOL, atol=1e-24)


def burn_noise(cfg: EstimatorConfig, dv: np.ndarray, with_mass: bool) -> np.ndarray:
    """The seeds' burn execution noise: along the Δv σ_along²|Δv|² (magnitude, plus the mass
    knowledge in the 9-state filter), across (σ_angle² + σ_hold²)|Δv|², plus a floor per axis."""
    mag = float(np.linalg.norm(dv))
    u = dv / mag
    along = cfg.magnitude_sigma ** 2 + (cfg.mass_fraction_sigma ** 2 if with_mass else 0.0)
    across = cfg.angle_sigma_rad ** 2 + cfg.attitude_hold_sigma_rad ** 2
    return (along * np.outer(u, u) + across * (np.eye(3) - np.outer(u, u))) * mag ** 2 \
        + cfg.velocity_floor_sigma ** 2 * np.eye(3)


@pytest.mark.parametrize('scale_state', [False, True])
def test_burn_adds_its_delta_v_and_execution_noise_at_thrust_start(scale_state):
    """A burn commanded at 10 s acts at 11 s (the nominal command delay). At 13 s the estimate
    differs from the same filter without the burn by exactly the impulse: position Δv·2 s, velocity
    Δv; and the covariance by the burn noise Qb carried 2 s: P_pp += 4 Qb, P_pv += 2 Qb, P_vv += Qb.
    With the Δv-scale state the mass part is the prior of k instead: v = v⁻ + k Δv linearised at
    k = 1 adds σ_k² Δv Δvᵀ, and k is correlated with the velocity by σ_k² Δv."""
    # A small longitudinal uncertainty keeps the covariance differences clear of cancellation.
    params = {'estimate_delta_v_scale': scale_state, 'initial.longitudinal_position_3sigma_m': 0.3}
    burnt, plain = at_rest(**params), at_rest(**params)
    for k in range(1, 11):
        burnt.step(k * NS_PER_S, None, None, None)
        plain.step(k * NS_PER_S, None, None, None)
    dv = np.array([4e-3, -3e-3, 1e-3])
    cmd = DeltaVCommand(10 * NS_PER_S, dv)
    for k, c in ((11, cmd), (12, None), (13, None)):
        e, diags = burnt.step(k * NS_PER_S, None, None, c)
        r, _ = plain.step(k * NS_PER_S, None, None, None)
        assert diags == []
        if k == 11:
            # At the thrust start itself the burn has not acted yet.
            assert np.array_equal(e.velocity, r.velocity) and np.array_equal(e.covariance, r.covariance)
    since = 13.0 - 11.0
    # 1e-8 m: the rounding of a 38.8e6 m range.
    assert np.allclose(e.position - r.position, dv * since, rtol=RTOL, atol=1e-8)
    assert np.allclose(e.velocity - r.velocity, dv, rtol=RTOL, atol=1e-15)
    cfg = burnt.config
    qb = burn_noise(cfg, dv, with_mass=not scale_state)
    if scale_state:
        qb = qb + cfg.mass_fraction_sigma ** 2 * np.outer(dv, dv)
    dP = e.covariance - r.covariance
    assert np.allclose(dP[0:3, 0:3], qb * since ** 2, rtol=1e-7, atol=1e-18)
    assert np.allclose(dP[0:3, 3:6], qb * since, rtol=1e-7, atol=1e-18)
    assert np.allclose(dP[3:6, 3:6], qb, rtol=1e-7, atol=1e-18)
    assert np.allclose(dP[6:9], 0.0, rtol=0.0, atol=1e-24)
    assert burnt.dv_scale == ((1.0, cfg.mass_fraction_sigma) if scale_state else (1.0, 0.0))


def test_burn_window_spans_the_burn_and_its_margins():
    """Thrust from 11 s for `burn.window_s` (0.6 s), ± `burn.margin_s` (0.2 s): samples tagged
    10.8 s to 11.8 s (both ends included) are inside the window and skipped; 10.75 s and 11.85 s
    are used."""
    est = at_rest()
    for k in range(1, 11):
        est.step(k * NS_PER_S, None, None, None)
    est.step(10 * NS_PER_S + 500_000_000, None, None, DeltaVCommand(10 * NS_PER_S, np.array([1e-3, 0.0, 0.0])))
    used = []
    for tag in (10.75, 10.8, 10.85, 11.75, 11.8, 11.85):
        n = est.updates['/sensors/shear']
        _, diags = est.step(int(round((tag + 0.1) * NS_PER_S)), shear_at(tag, [0.0, 0.0]), None, None)
        assert diags == []
        used.append(est.updates['/sensors/shear'] - n)
    assert used == [1, 0, 0, 0, 0, 1]
    assert est.skipped_during_burn == 4


def test_sample_tagged_before_the_pending_burn_is_processed_before_it():
    """A burn acts at 11 s; a sample tagged 10.5 s but delivered at 12 s (after the burn was
    registered) updates the pre-burn state: the result equals updating first and burning after."""
    dv = np.array([2e-3, 0.0, 0.0])
    late, ref = at_rest(), at_rest()
    for k in range(1, 11):
        late.step(k * NS_PER_S, None, None, None)
        ref.step(k * NS_PER_S, None, None, None)
    sample = shear_at(10.5, [0.3, 0.0])
    ref.step(10 * NS_PER_S + 500_000_000, sample, None, None)
    e_ref, _ = ref.step(12 * NS_PER_S, None, None, DeltaVCommand(10 * NS_PER_S, dv))
    late.step(10 * NS_PER_S + 500_000_000, None, None, DeltaVCommand(10 * NS_PER_S, dv))
    e, diags = late.step(12 * NS_PER_S, sample, None, None)
    assert diags == [] and late.updates['/sensors/shear'] == 1
    assert np.allclose(state_of(e), state_of(e_ref), rtol=RTOL, atol=1e-15)
    assert np.allclose(e.covariance, e_ref.covariance, rtol=1e-7, atol=1e-24)


@pytest.mark.parametrize('scale_state', [False, True])
@pytest.mark.parametrize('earliest', [8.6, 0.0])
def test_first_step_moves_the_initial_state_back_to_the_earliest_tag(earliest, scale_state):
    """The initial estimate describes the first tick (10 s); samples delivered with it are tagged
    9 s and `earliest` (0 s: exactly `gate.max_age_s` before the tick, still accepted). The filter
    moves the state back to the earliest tag with the exact inverse transition, so samples that
    agree with the initial motion have zero innovation and change nothing."""
    v = np.array([0.01, -0.02, 0.3])
    est = Estimator(config(**{'initial.position_m': [0.0, 0.0, D], 'initial.velocity_mps': v.tolist(),
                              'estimate_delta_v_scale': scale_state}))
    assert est.last_nis == {}
    p10 = np.array([0.0, 0.0, D])
    back = 10.0 - earliest
    e, diags = est.step(10 * NS_PER_S, shear_at(9.0, (p10 - v)[:2]), range_at(earliest, (p10 - back * v)[2]), None)
    assert diags == [] and est.updates == {'/sensors/shear': 1, '/sensors/range': 1}
    assert est.last_nis['/sensors/shear'] == pytest.approx(0.0, abs=1e-12)
    assert est.last_nis['/sensors/range'] == pytest.approx(0.0, abs=1e-12)
    # 1 µm: rounding of a 38.8e6 m range; not moving back, or moving by the wrong time, errs by cm.
    assert np.allclose(e.position, p10, rtol=0.0, atol=1e-6)
    assert np.allclose(e.velocity, v, rtol=0.0, atol=1e-12)


@pytest.mark.parametrize('scale_state', [False, True])
@pytest.mark.parametrize('topic', ['/sensors/shear', '/sensors/range'])
def test_gate_reopening_resets_the_measured_axes_then_updates(topic, scale_state):
    """After `reopen_after` χ² rejections in a row the sensor's axes are reset: their position
    variance becomes max(initial, innovation²), velocity and acceleration variances the initial
    ones, all their cross-terms zero (the other axes, and the Δv scale, keep theirs); then the
    sample is used. The published covariance is the textbook update of that reset prior."""
    est = at_rest(**{'gate.reopen_after': 2, 'estimate_delta_v_scale': scale_state})
    n = est.n_states
    # A burn first, so that the Δv scale is correlated with the velocity (cross-terms to keep).
    est.step(1 * NS_PER_S, shear_at(1.0, [0.0, 0.0]), range_at(1.0, D), None)
    est.step(2 * NS_PER_S, shear_at(2.0, [0.0, 0.0]), range_at(2.0, D), DeltaVCommand(NS_PER_S, np.full(3, 1e-3)))
    est.step(3 * NS_PER_S, shear_at(3.0, [0.002, 0.002]), range_at(3.0, D + 3e-3), None)
    if topic == '/sensors/shear':
        axes, bad, z, R = [0, 1], shear_at(4.0, [3.0, -2.0]), np.array([3.5, -2.5]), np.eye(2) * SHEAR_VAR
        wrong = shear_at(5.0, z)
    else:
        axes, bad, z, R = [2], range_at(4.0, D + 9e3), np.array([D + 9.5e3]), np.array([[RANGE_VAR]])
        wrong = range_at(5.0, z[0])
    pair = (bad, None) if topic == '/sensors/shear' else (None, bad)
    _, diags = est.step(4 * NS_PER_S, *pair, None)
    assert [d.values['reason'][:15] for d in diags] == ['innovation gate']
    F, Q = transition(1.0, est.config.jerk_psd, est.config.velocity_psd, n)
    x_pred, P_pred = F @ est.x, F @ est.P @ F.T + Q
    pair = (wrong, None) if topic == '/sensors/shear' else (None, wrong)
    e, diags = est.step(5 * NS_PER_S, *pair, None)
    (d,) = diags
    assert d.level == Level.WARN and d.name == 'estimator' and d.message == f'{topic}: gate reopened, axes reset'
    assert d.values == {'topic': topic, 'consecutive_rejections': '2'}
    init = est.config.initial_covariance
    reset = P_pred.copy()
    states = [k + 3 * j for j in range(3) for k in axes]
    reset[states, :] = 0.0
    reset[:, states] = 0.0
    for i in states:
        reset[i, i] = init[i, i]
    for row, i in enumerate(axes):
        reset[i, i] = max(init[i, i], (z[row] - x_pred[i]) ** 2)
        assert reset[i, i] == (z[row] - x_pred[i]) ** 2 > init[i, i]
    x, P, _ = textbook_update(x_pred, reset, selector(axes, n), z, R)
    assert np.allclose(state_of(e), x[:9], rtol=RTOL, atol=1e-12)
    assert np.allclose(e.covariance, P[:9, :9], rtol=RTOL, atol=1e-20)
    assert est.rejected[topic] == 1
    if scale_state:
        assert est.P[9, 9] == pytest.approx(P[9, 9], rel=RTOL)
        assert np.allclose(est.P[:9, 9], P[:9, 9], rtol=RTOL, atol=1e-24)


def test_gate_counts_only_consecutive_rejections():
    """An accepted sample between two gate rejections restarts the count: with reopen_after = 2
    the gate then still rejects (no reset)."""
    est = at_rest(**{'gate.reopen_after': 2})
    est.step(1 * NS_PER_S, shear_at(1.0, [0.0, 0.0]), None, None)
    reasons = []
    for k, xy in ((2, [3.0, 0.0]), (3, [0.0, 0.0]), (4, [3.0, 0.0])):
        _, diags = est.step(k * NS_PER_S, shear_at(float(k), xy), None, None)
        reasons += [d.message for d in diags]
    assert len(reasons) == 2 and all('innovation gate' in r for r in reasons)
    assert est.rejected == {'/sensors/shear': 2, '/sensors/range': 0, '/gnc/delta_v_cmd': 0}
    # The second rejection in a row reopens; after it the count starts again from zero.
    for k, xy, expected in ((5, [6.0, 0.0], 'gate reopened'), (6, [-6.0, 0.0], 'innovation gate'),
                            (7, [-6.0, 0.0], 'gate reopened')):
        _, diags = est.step(k * NS_PER_S, shear_at(float(k), xy), None, None)
        assert len(diags) == 1 and expected in diags[0].message and diags[0].name == 'estimator', (k, diags)


@pytest.mark.parametrize('topic', ['/sensors/shear', '/sensors/range'])
def test_a_first_sample_beyond_the_gate_is_rejected_not_reopened(topic):
    """The count of rejections in a row starts at zero: with `gate.reopen_after` 2, the very first
    sample beyond the gate is rejected."""
    est = at_rest(**{'gate.reopen_after': 2})
    pair = (shear_at(1.0, [3.0, 0.0]), None) if topic == '/sensors/shear' else (None, range_at(1.0, D + 9e3))
    _, diags = est.step(NS_PER_S, *pair, None)
    assert [d.values['reason'][:15] for d in diags] == ['innovation gate']


def test_gate_boundaries_are_the_configured_nis():
    """A shear innovation with NIS just below `gate.nis_shear` is used, just above it rejected;
    likewise for range with `gate.nis_range` (set different from the shear gate)."""
    for nis, used in ((24.9, 1), (25.1, 0)):
        est = at_rest(**{'gate.nis_range': 9.0})
        P = est.config.initial_covariance
        d = math.sqrt(nis * (P[0, 0] + SHEAR_VAR))
        est.step(1 * NS_PER_S, shear_at(1.0, [d, 0.0]), None, None)
        assert est.updates['/sensors/shear'] == used
    for nis, used in ((8.9, 1), (9.1, 0)):
        est = at_rest(**{'gate.nis_range': 9.0})
        P = est.config.initial_covariance
        d = math.sqrt(nis * (P[2, 2] + RANGE_VAR))
        est.step(1 * NS_PER_S, None, range_at(1.0, D + d), None)
        assert est.updates['/sensors/range'] == used


def test_innovation_exactly_at_the_gate_is_used():
    """Prior variance 0.25 m² (3σ 1.5 m) and sample variance 0.75 m² make S = I exactly: a shear
    innovation (3, 4) m and a range innovation of 5 m have NIS exactly 25, the gate, and are used."""
    est = at_rest(**{'initial.lateral_position_3sigma_m': 1.5, 'initial.longitudinal_position_3sigma_m': 1.5})
    est.step(NS_PER_S, shear_at(1.0, [3.0, 4.0], var=0.75), range_at(1.0, D + 5.0, var=0.75), None)
    assert est.last_nis == {'/sensors/shear': 25.0, '/sensors/range': 25.0}
    assert est.updates == {'/sensors/shear': 1, '/sensors/range': 1}


def test_plausibility_bounds_are_the_configured_ones():
    """Each bound of `gate.*` rejects just beyond its value and accepts just within (a generous χ²
    gate so that only the bound decides)."""
    overrides = {'gate.nis_shear': 1e6, 'gate.nis_range': 1e6, 'initial.lateral_position_3sigma_m': 1e3,
                 'initial.longitudinal_position_3sigma_m': 1e9}
    cases = [
        (shear_at(1.0, [0.0, 19.9]), None), (shear_at(1.0, [-20.1, 0.0]), 'absurd value'),
        (shear_at(1.0, [0.0, 0.0], var=9.9 ** 2), None),
        (shear_at(1.0, [0.0, 0.0], var=10.1 ** 2), 'covariance implausibly large'),
        (range_at(1.0, 1.01e6), None), (range_at(1.0, 0.99e6), 'absurd value'),
        (range_at(1.0, 1.99e8), None), (range_at(1.0, 2.01e8), 'absurd value'),
        (range_at(1.0, D, var=0.99e5 ** 2), None),
        # The bounds themselves are plausible.
        (shear_at(1.0, [20.0, 0.0]), None), (shear_at(1.0, [0.0, 0.0], var=10.0 ** 2), None),
        (range_at(1.0, 1e6), None), (range_at(1.0, 2e8), None), (range_at(1.0, D, var=1e5 ** 2), None),
        (range_at(1.0, D, var=1.01e5 ** 2), 'covariance implausibly large'),
        (ShearMeasurement(NS_PER_S, np.zeros(2), np.diag([0.01, -0.01])), 'covariance not positive definite'),
        (ShearMeasurement(NS_PER_S, np.zeros(2), np.array([[0.01, 0.02], [0.02, 0.01]])),
         'covariance not positive definite'),
        # Singular (determinant exactly 0): not positive definite either.
        (ShearMeasurement(NS_PER_S, np.zeros(2), np.array([[0.01, 0.01], [0.01, 0.01]])),
         'covariance not positive definite'),
        # Not positive definite once symmetrised (off-diagonal 0.012 > 0.01), though its determinant
        # as given is positive: the filter uses the symmetric part.
        (ShearMeasurement(NS_PER_S, np.zeros(2), np.array([[0.01, 0.0], [0.024, 0.01]])),
         'covariance not positive definite'),
    ]
    for m, reason in cases:
        est = at_rest(**overrides)
        est.step(NS_PER_S // 2, None, None, None)
        shear, rng = (m, None) if isinstance(m, ShearMeasurement) else (None, m)
        assert est.screen(NS_PER_S, m) == reason, (m, reason)
        _, diags = est.step(NS_PER_S, shear, rng, None)
        assert [d.values['reason'] for d in diags] == ([reason] if reason else []), (m, reason)


def test_time_tag_bounds_are_the_configured_tolerances():
    """`gate.future_tolerance_s` (0.25 s) after the tick, `gate.max_age_s` (10 s) before it and
    `gate.late_tolerance_s` (0.25 s) before the filter time, each just within and just beyond."""
    def reason_at(tick_s, tag_s, filter_s=None):
        est = at_rest()
        if filter_s is not None:
            est.step(int(round(filter_s * NS_PER_S)), shear_at(filter_s, [0.0, 0.0]), None, None)
        return est.screen(int(round(tick_s * NS_PER_S)), range_at(tag_s, D))
    assert reason_at(20.0, 20.24, filter_s=19.5) is None
    assert reason_at(20.0, 20.26, filter_s=19.5) == 'time tag in the future'
    assert reason_at(20.0, 10.01, filter_s=5.0) is None
    assert reason_at(20.0, 9.99, filter_s=5.0) == 'stale time tag'
    assert reason_at(20.0, 14.76, filter_s=15.0) is None
    assert reason_at(20.0, 14.74, filter_s=15.0) == 'older than filter time'
    # The bounds themselves are accepted (integer ns, so exactly representable).
    assert reason_at(20.0, 20.25, filter_s=19.5) is None
    assert reason_at(20.0, 10.0, filter_s=5.0) is None
    assert reason_at(20.0, 14.75, filter_s=15.0) is None


def test_command_bounds():
    """|Δv| up to `burn.max_delta_v_mps` (0.1 m/s, included) is applied, above it rejected with an
    incrementing counter; a command repeated with its stamp is applied once."""
    est = at_rest()
    est.step(NS_PER_S, None, None, None)
    _, diags = est.step(2 * NS_PER_S, None, None, DeltaVCommand(NS_PER_S, np.array([0.0, 0.1, 0.0])))
    assert diags == []
    for k in (3, 4):
        _, diags = est.step(k * NS_PER_S, None, None, DeltaVCommand((k - 1) * NS_PER_S, np.array([0.0, 0.1001, 0.0])))
        (d,) = diags
        assert d.level == Level.WARN and d.values['rejected_total'] == str(k - 2)
        assert d.values['reason'] == 'implausible |dv| 0.1 m/s'
    e, _ = est.step(10 * NS_PER_S, None, None, None)
    assert e.velocity[1] == pytest.approx(0.1, rel=RTOL)
    assert est.rejected['/gnc/delta_v_cmd'] == 2


def test_restore_takes_the_published_estimate_as_it_is():
    """Restored from an estimate stamped 3.5 s whose covariance has rounding asymmetry: a step at
    that time returns it, covariance symmetrised; the next step at 6 s (no other step between)
    predicts it over 2.5 s (F, F P Fᵀ + Q), without the burn pending at the restore (acting at 5 s);
    the hidden Δv scale restarts at its prior 1 ± σ_mass; the tag history is forgotten: a sample
    tagged before the last one seen before the restore is used."""
    rng = np.random.default_rng(12)
    A = rng.normal(size=(9, 9))
    cov = A @ A.T * 1e-4
    cov[0, 1] += 1e-12
    sym = 0.5 * (cov + cov.T)
    pos, vel, acc = np.array([0.2, -0.1, D]), np.array([1e-4, 0.0, 0.02]), np.array([1e-6, 2e-6, 0.0])
    for scale_state in (False, True):
        restored = []
        for first_tick in (3_500_000_000, 6 * NS_PER_S):
            est = at_rest(estimate_delta_v_scale=scale_state)
            for k in range(1, 5):
                est.step(k * NS_PER_S, shear_at(float(k), [0.0, 0.0]), None,
                         DeltaVCommand(4 * NS_PER_S, np.ones(3) * 1e-3) if k == 4 else None)
            est.restore(StateEstimate(3_500_000_000, pos, vel, acc, cov))
            e, diags = est.step(first_tick, None, None, None)
            assert diags == []
            restored.append((est, e))
        (_, e), (est, e6) = restored
        assert np.array_equal(e.position, pos) and np.array_equal(e.velocity, vel)
        assert np.array_equal(e.acceleration, acc)
        assert np.allclose(e.covariance, sym, rtol=0.0, atol=1e-20)
        F, _ = van_loan(2.5, 0.0, 0.0)
        Q = process_noise(2.5, est.config.jerk_psd, est.config.velocity_psd)
        assert np.allclose(state_of(e6), F @ np.concatenate([pos, vel, acc]), rtol=RTOL, atol=1e-8)
        assert np.allclose(e6.covariance, F @ sym @ F.T + Q, rtol=RTOL, atol=1e-20)
        assert est.dv_scale == ((1.0, est.config.mass_fraction_sigma) if scale_state else (1.0, 0.0))
        _, diags = est.step(6 * NS_PER_S, shear_at(3.7, [0.2, -0.1]), None, None)
        assert diags == [] and est.updates['/sensors/shear'] == 5
    with pytest.raises(ValueError, match='non-finite'):
        est.restore(StateEstimate(0, pos, vel, np.array([0.0, np.nan, 0.0]), cov))


def test_screen_before_the_first_step_judges_what_the_first_step_will_do():
    """A node shell may screen a queued sample before the filter's first step (a rogue message on
    the first tick). Then no filter time exists yet; the first step moves the state back to the
    earliest tag within `gate.max_age_s`, so only the sample itself and the tick bound it."""
    est = at_rest()
    assert est.screen(10 * NS_PER_S, shear_at(9.0, [0.1, 0.0])) is None
    assert est.screen(10 * NS_PER_S, shear_at(10.5, [0.1, 0.0])) == 'time tag in the future'
    assert est.screen(10 * NS_PER_S, shear_at(-0.5, [0.1, 0.0])) == 'stale time tag'
    assert est.screen(10 * NS_PER_S, shear_at(9.0, [30.0, 0.0])) == 'absurd value'
    _, diags = est.step(10 * NS_PER_S, shear_at(9.0, [0.1, 0.0]), None, None)
    assert diags == [] and est.updates['/sensors/shear'] == 1


def test_every_diagnostic_is_stamped_with_its_tick():
    """Rejected samples (plausibility, time tag, χ² gate), rejected commands and a gate reset are
    reported at the tick time that processed them."""
    est = at_rest(**{'gate.reopen_after': 2})
    est.step(1 * NS_PER_S, shear_at(1.0, [0.0, 0.0]), range_at(1.0, D), None)
    inputs = {
        2: (shear_at(2.0, [30.0, 0.0]), None, None),
        3: (shear_at(3.0, [3.0, 0.0]), range_at(5.0, D), DeltaVCommand(2 * NS_PER_S, np.array([np.nan, 0.0, 0.0]))),
        4: (shear_at(4.0, [3.0, 0.0]), None, DeltaVCommand(3 * NS_PER_S, np.array([0.5, 0.0, 0.0]))),
    }
    seen = []
    for k, (shear, rng, burn) in inputs.items():
        _, diags = est.step(k * NS_PER_S, shear, rng, burn)
        assert diags and all(d.stamp_ns == k * NS_PER_S for d in diags)
        seen += [d.message for d in diags]
    assert [m.split(':')[0] for m in seen] == [
        'rejected /sensors/shear', 'rejected /gnc/delta_v_cmd', 'rejected /sensors/shear', 'rejected /sensors/range',
        'rejected /gnc/delta_v_cmd', '/sensors/shear']


def test_burn_learnt_after_the_filter_passed_it_is_applied_first_with_its_shift():
    """A command that reaches the filter late (thrust at 9.5 s, filter already at 10.7 s) is
    applied at the filter time with the motion it caused in the 1.2 s since (position Δv·1.2 s,
    P_pp += 1.44 Qb, P_pv += 1.2 Qb, P_vv += Qb), before the sample processed with it (tagged
    10.6 s, within the late tolerance, outside the burn window [9.3, 10.3] s); then the estimate
    is predicted to 11 s."""
    est = at_rest()
    est.step(1 * NS_PER_S, shear_at(1.0, [0.0, 0.0]), range_at(1.0, D), None)
    est.step(10_700_000_000, None, range_at(10.7, D), None)
    x0, P0 = est.x.copy(), est.P.copy()
    dv = np.array([3e-3, 1e-3, 0.0])
    z = np.array([0.01, 0.004])
    e, diags = est.step(11 * NS_PER_S, shear_at(10.6, z), None, DeltaVCommand(8_500_000_000, dv))
    assert diags == [] and est.updates['/sensors/shear'] == 2
    qb = burn_noise(est.config, dv, with_mass=True)
    since = 1.2
    x, P = x0.copy(), P0.copy()
    x[0:3] += dv * since
    x[3:6] += dv
    P[0:3, 0:3] += qb * since ** 2
    P[0:3, 3:6] += qb * since
    P[3:6, 0:3] += qb * since
    P[3:6, 3:6] += qb
    x, P, _ = textbook_update(x, P, selector([0, 1]), z, np.eye(2) * SHEAR_VAR)
    F, _ = van_loan(0.3, 0.0, 0.0)
    Q = process_noise(0.3, est.config.jerk_psd, est.config.velocity_psd)
    assert np.allclose(state_of(e), F @ x, rtol=RTOL, atol=1e-8)
    assert np.allclose(e.covariance, F @ P @ F.T + Q, rtol=1e-8, atol=1e-20)


def test_a_burn_due_exactly_at_a_processed_tag_stays_pending():
    """Without burn window or margin, a sample tagged after the tick is processed at the tick,
    which is the thrust start of the last command (the earlier burn is committed on the way):
    that burn must not be lost. Two ticks later the velocity carries both Δv (the sample's gain on
    the velocity, σ_p² / σ_R² ≈ 1e-10 of an innovation of mm, is far below the 1e-7 m/s bound)."""
    params = {'burn.window_s': 0.0, 'burn.margin_s': 0.0, 'gate.max_sigma_shear_m': 1e6}
    est, ref = at_rest(**params), at_rest(**params)
    dv_a, dv_b = np.array([1e-3, 0.0, 0.0]), np.array([0.0, 2e-3, 0.0])
    for f, with_burns in ((est, True), (ref, False)):
        f.step(8 * NS_PER_S, None, None, None)
        f.step(9 * NS_PER_S, None, None, DeltaVCommand(7 * NS_PER_S, dv_a) if with_burns else None)
        f.step(10 * NS_PER_S, None, None, None)
        f.step(11 * NS_PER_S, shear_at(11.1, [0.0, 0.0], var=1e4), None,
               DeltaVCommand(10 * NS_PER_S, dv_b) if with_burns else None)
        assert f.updates['/sensors/shear'] == 1
    e, _ = est.step(13 * NS_PER_S, None, None, None)
    r, _ = ref.step(13 * NS_PER_S, None, None, None)
    assert np.allclose(e.velocity - r.velocity, dv_a + dv_b, rtol=0.0, atol=1e-7)


def test_a_non_finite_tick_is_undone_and_reported():
    """Validated inputs cannot make the estimate non-finite, so the guard is exercised with a
    configuration no parameter file can give (an infinite jerk psd, bypassing validation): the
    tick's sample makes the state NaN, the filter goes back to the state before the tick and
    reports one ERROR."""
    cfg = dataclasses.replace(config(**{'initial.position_m': [0.0, 0.0, D]}), jerk_psd=math.inf)
    est = Estimator(cfg)
    e, diags = est.step(NS_PER_S, shear_at(1.0, [0.1, 0.0]), range_at(1.0, D), None)
    assert diags == [] and np.isfinite(e.covariance).all()
    x1, P1, t1 = est.x.copy(), est.P.copy(), est.t_ns
    with np.errstate(invalid='ignore', over='ignore'):      # inf · 0 in the transition, on purpose
        _, diags = est.step(2 * NS_PER_S, shear_at(2.0, [0.1, 0.0]), None, None)
    errors = [d for d in diags if d.level == Level.ERROR]
    assert len(errors) == 1
    (d,) = errors
    assert (d.stamp_ns, d.name, d.message, d.values) == (2 * NS_PER_S, 'estimator',
                                                         'non-finite estimate: tick discarded', {})
    assert np.array_equal(est.x, x1) and np.array_equal(est.P, P1) and est.t_ns == t1


def embed10(m9: np.ndarray) -> np.ndarray:
    m = np.zeros((10, 10))
    m[:9, :9] = m9
    return m


def transition10(dt: float) -> np.ndarray:
    """Van Loan's F for [p, v, a] with the Δv scale k held constant."""
    F = embed10(van_loan(dt, 0.0, 0.0)[0])
    F[9, 9] = 1.0
    return F


def test_burn_with_the_delta_v_scale_state_is_its_linearisation_then_updated():
    """10 states: a burn acting at 11 s maps (x, P) by x ↦ x + g·k, P ↦ J P Jᵀ with g = ∂[p, v]/∂k
    = [0, Δv, 0, 0] and J = I + g e_kᵀ, plus the burn noise (magnitude only: the mass error is k's
    prior). A sample tagged 13 s commits it: the published estimate and k's row of P are that map,
    carried 2 s, then the textbook update."""
    est = at_rest(estimate_delta_v_scale=True, **{'initial.longitudinal_position_3sigma_m': 0.3})
    est.step(10 * NS_PER_S, shear_at(10.0, [0.0, 0.0]), None, None)
    x0, P0 = est.x.copy(), est.P.copy()
    dv = np.array([4e-3, -3e-3, 1e-3])
    est.step(11 * NS_PER_S, None, None, DeltaVCommand(10 * NS_PER_S, dv))
    z = np.array([0.01, -0.004])
    e, diags = est.step(13 * NS_PER_S, shear_at(13.0, z), None, None)
    assert diags == []
    cfg = est.config
    F1, F2 = transition10(1.0), transition10(2.0)
    Q1, Q2 = (embed10(process_noise(dt, cfg.jerk_psd, cfg.velocity_psd)) for dt in (1.0, 2.0))
    x, P = F1 @ x0, F1 @ P0 @ F1.T + Q1
    g = np.zeros(10)
    g[3:6] = dv
    J = np.eye(10) + np.outer(g, np.eye(10)[9])
    x, P = x + g * x[9], J @ P @ J.T
    P[3:6, 3:6] += burn_noise(cfg, dv, with_mass=False)
    x, P = F2 @ x, F2 @ P @ F2.T + Q2
    x, P, _ = textbook_update(x, P, selector([0, 1], 10), z, np.eye(2) * SHEAR_VAR)
    assert np.allclose(state_of(e), x[:9], rtol=RTOL, atol=1e-8)
    assert np.allclose(e.covariance, P[:9, :9], rtol=1e-8, atol=1e-20)
    assert np.allclose(est.P[:, 9], P[:, 9], rtol=1e-8, atol=1e-20)
    assert est.dv_scale[0] == pytest.approx(x[9], rel=1e-12)


def test_a_learnt_delta_v_scale_scales_the_next_burn():
    """After a burn whose velocity change the samples show 20 % larger than commanded, k has
    moved off 1; the next burn then moves the mean by exactly k·Δv (velocity) and k·Δv·t
    (position) against the same filter without that burn."""
    est, ref = at_rest(estimate_delta_v_scale=True), at_rest(estimate_delta_v_scale=True)
    dv1, dv2 = np.array([5e-3, 0.0, 0.0]), np.array([0.0, 4e-3, 0.0])
    for k in range(1, 41):
        burn = DeltaVCommand(4 * NS_PER_S, dv1) if k == 5 else None
        # Truth: at rest until 5 s, then moving at 1.2·dv1.
        xy = [1.2 * dv1[0] * max(0.0, k - 5.0), 0.0]
        for f in (est, ref):
            f.step(k * NS_PER_S, shear_at(float(k), xy, var=1e-6) if k not in (5, 6) else None, None, burn)
    k_scale = est.dv_scale[0]
    assert abs(k_scale - 1.0) > 0.05
    e0, _ = est.step(41 * NS_PER_S, None, None, DeltaVCommand(40 * NS_PER_S, dv2))
    r0, _ = ref.step(41 * NS_PER_S, None, None, None)
    e, _ = est.step(44 * NS_PER_S, None, None, None)
    r, _ = ref.step(44 * NS_PER_S, None, None, None)
    assert np.array_equal(e0.velocity, r0.velocity)
    assert np.allclose(e.velocity - r.velocity, k_scale * dv2, rtol=1e-9, atol=1e-15)
    assert np.allclose(e.position - r.position, k_scale * dv2 * 3.0, rtol=1e-9, atol=1e-8)
