"""Disk deadband controller: the nondimensional targeting problem against the reference
solutions of docs/design.md section 6, containment of every planned trajectory, convergence of repeated drifts to the
vertical trajectory on ideal dynamics, the double-threshold logic and longitudinal rate damping."""
import json
import math

import numpy as np
import pytest

from starshade_gnc.config import CONTROLLER_PARAMS, ControllerConfig
from starshade_gnc.deadband import DeadbandController, plan_drift, trajectory_nd
from starshade_gnc.longitudinal import rate_damping_dv
from starshade_msgs_py.params import ParameterError, validate
from starshade_msgs_py.types import NS_PER_S, BurnReason, Level, StateEstimate

WELL = np.array([0.0, -1.0])


def controller(**overrides) -> DeadbandController:
    return DeadbandController(ControllerConfig.from_params(validate(CONTROLLER_PARAMS, overrides)))


def estimate(p_lat, v_lat, a_lat, t_s=1000.0, vz=0.0, az=0.0) -> StateEstimate:
    return StateEstimate(int(t_s * NS_PER_S), np.array([p_lat[0], p_lat[1], 38.8e6]),
                         np.array([v_lat[0], v_lat[1], vz]), np.array([a_lat[0], a_lat[1], az]),
                         np.eye(9) * 1e-6)


# Containment tolerance (units of R): the tangent angle is limited to 60° to within root accuracy.
INSIDE_TOL = 1e-7
END_TOL = 1e-7


def check_plan(p0, plan, inside=1.0):
    """The plan reaches the well at T and stays inside the circle."""
    end = trajectory_nd(p0, plan.v0, [plan.drift_time])[0]
    assert np.allclose(end, WELL, atol=END_TOL)
    t = np.linspace(0.0, plan.drift_time, 2001)
    traj = trajectory_nd(p0, plan.v0, t)
    r = np.hypot(traj[:, 0], traj[:, 1])
    if np.hypot(*p0) <= 1.0:
        assert r.max() <= inside + INSIDE_TOL
    return traj, r


# ----------------------------------------------------------------------------- targeting problem

@pytest.mark.parametrize('p0, T_ref', [
    ((0.0, -1.0), 4.0),
    ((0.5, -0.866), 3.8976),
    ((-0.7, -0.7), 3.7685),
    ((0.9, 0.0), 3.1937),
    ((0.0, 0.0), 2.0 + math.sqrt(2.0)),
])
def test_reference_solutions(p0, T_ref):
    plan = plan_drift(p0)
    # docs/design.md quotes 4 decimals; the exact values are reproduced to 1e-6 below for the cases
    # with a closed form, and these agree with the quoted digits.
    assert plan.drift_time == pytest.approx(T_ref, abs=5e-5)
    check_plan(p0, plan)
    q = plan.tangent_point
    assert np.hypot(*q) == pytest.approx(1.0, abs=1e-12)
    # Tangency: the velocity at the tangent point is perpendicular to the radius.
    # Tangency: the trajectory reaches the circle exactly at q (and never crosses it: check_plan).
    t_q = _time_at(p0, plan, q)
    assert np.linalg.norm(trajectory_nd(p0, plan.v0, [t_q])[0] - q) <= 1e-7
    assert q[1] >= 0.5 - 1e-12          # within 60° of the top


def _time_at(p0, plan, q):
    """Time of closest approach to q: grid search, then Newton on (p(t) − q)·p'(t) = 0."""
    t = np.linspace(0.0, plan.drift_time, 20001)
    traj = trajectory_nd(p0, plan.v0, t)
    tq = float(t[np.argmin(np.linalg.norm(traj - q, axis=1))])
    for _ in range(20):
        d = trajectory_nd(p0, plan.v0, [tq])[0] - q
        vel = plan.v0 - np.array([0.0, tq])
        f = d @ vel
        df = vel @ vel + d @ np.array([0.0, -1.0])
        if abs(f) < 1e-15 or df == 0.0:
            break
        tq -= f / df
    return tq


def test_reference_values_to_1e6():
    """The exact reference values behind the rounded reference digits: the well (4, v0 = (0, 2)),
    the centre (2 + √2), and the three off-axis starts, recomputed by an independent brute-force
    maximisation over tangent points."""
    plan = plan_drift((0.0, -1.0))
    assert plan.drift_time == pytest.approx(4.0, abs=1e-9)
    assert np.allclose(plan.v0, [0.0, 2.0], atol=1e-9)
    assert plan_drift((0.0, 0.0)).drift_time == pytest.approx(2.0 + math.sqrt(2.0), abs=1e-9)
    for p0 in [(0.5, -0.866), (-0.7, -0.7), (0.9, 0.0)]:
        assert plan_drift(p0).drift_time == pytest.approx(_brute_force_T(p0), abs=1e-6)


def _brute_force_T(p0):  # noqa: N802  (T: the drift time of the notation)
    """Independent solution: for each tangent angle φ, the arc q → well fixes the velocity at q;
    integrate backward and find the φ whose backward arc passes through p0 (root of the
    perpendicular miss distance), by bisection on a fine grid."""
    x0, y0 = p0

    def miss(phi):
        c, s_ = math.cos(phi), math.sin(phi)
        tau = math.sqrt(2.0 * (1.0 + 1.0 / c))
        sv = -(s_ / c) / tau
        u = np.array([sv * c, -sv * s_])
        # backward: p(σ) = q − uσ − ½σ²ŷ; choose σ to match x, report y miss
        if abs(u[0]) < 1e-15:
            return None
        sig = (s_ - x0) / u[0]
        if sig < 0:
            return None
        y = c - u[1] * sig - 0.5 * sig * sig
        return y - y0, sig + tau

    best = None
    phis = np.linspace(-math.pi / 3, math.pi / 3, 20001)
    vals = [miss(p) for p in phis]
    for i in range(len(phis) - 1):
        a, b = vals[i], vals[i + 1]
        if a is None or b is None or np.sign(a[0]) == np.sign(b[0]):
            continue
        lo, hi = phis[i], phis[i + 1]
        for _ in range(80):
            mid = 0.5 * (lo + hi)
            m = miss(mid)
            if m is None:
                break
            if np.sign(m[0]) == np.sign(miss(lo)[0]):
                lo = mid
            else:
                hi = mid
        T = miss(0.5 * (lo + hi))[1]
        best = T if best is None else max(best, T)
    return best


@pytest.mark.parametrize('alpha_deg', [1.0, 15.0, 45.0, 60.0, 90.0, 110.0, 120.0])
def test_closed_form_on_circle(alpha_deg):
    """Start on the circle at angle α from the well: tangent point at α/2 from the top and
    T = 2√(2C(1+C)), C = cos(α/2), both to 1e-6."""
    for sign in (+1.0, -1.0):
        a = math.radians(alpha_deg)
        p0 = (sign * math.sin(a), -math.cos(a))
        plan = plan_drift(p0)
        C = math.cos(a / 2.0)
        assert plan.drift_time == pytest.approx(2.0 * math.sqrt(2.0 * C * (1.0 + C)), abs=1e-6)
        phi = math.atan2(plan.tangent_point[0], plan.tangent_point[1])
        assert abs(phi) == pytest.approx(a / 2.0, abs=1e-6)
        assert np.sign(phi) == sign        # on the start's side of the top
        check_plan(p0, plan)


def test_every_planned_trajectory_stays_inside():
    rng = np.random.default_rng(7)
    n = 3000
    r = np.sqrt(rng.uniform(0.0, 1.0, n))
    r[:200] = 1.0                                   # starts on the circle, all around it
    th = rng.uniform(0.0, 2.0 * np.pi, n)
    worst = 0.0
    for ri, ti in zip(r, th):
        p0 = (ri * math.cos(ti), ri * math.sin(ti))
        plan = plan_drift(p0)
        _, rad = check_plan(p0, plan)
        assert abs(np.hypot(*plan.tangent_point) - 1.0) < 1e-9      # a tangent solution, no fallback
        worst = max(worst, rad.max())
        # The drift can never beat the global optimum from the well.
        assert 0.0 < plan.drift_time <= 4.0 + 1e-9
    assert worst <= 1.0 + INSIDE_TOL


def test_starts_outside_the_circle():
    """Burns fire beyond the targeting radius (inner threshold = targeting radius; outer threshold
    at 0.9/0.7 ≈ 1.29). Every plan ends at the well and never goes beyond |p0|. Where the tangent
    solution exists the trajectory enters once and stays inside the circle; elsewhere (outside,
    above the well's level) the horizontal throw moves inward from the start."""
    rng = np.random.default_rng(3)
    fallbacks = 0
    for _ in range(2000):
        r0 = rng.uniform(1.0, 0.9 / 0.7)
        th = rng.uniform(0.0, 2.0 * np.pi)
        p0 = np.array([r0 * math.cos(th), r0 * math.sin(th)])
        plan = plan_drift(p0)
        t = np.linspace(0.0, plan.drift_time, 4001)
        traj = trajectory_nd(p0, plan.v0, t)
        rad = np.hypot(traj[:, 0], traj[:, 1])
        assert np.allclose(traj[-1], WELL, atol=END_TOL)
        assert rad.max() <= r0 + INSIDE_TOL
        if np.allclose(plan.tangent_point, p0):
            fallbacks += 1
            assert p0[1] > -1.0
            assert plan.v0 @ p0 <= 0.0 and np.all(np.diff(rad[:100]) < 0.0)
        else:
            entered = np.argmax(rad <= 1.0 + 1e-12)
            assert rad[entered:].max() <= 1.0 + INSIDE_TOL
    assert 100 < fallbacks < 1900


@pytest.mark.parametrize('x0', [0.3, -0.3, 0.6])
def test_starts_where_the_quartic_loses_its_leading_term(x0):
    """Starts outside the circle on the parabola x0² = 2(1 + y0), where the quartic's t⁴
    coefficient vanishes and it degenerates to a cubic: the plan still ends at the well and never
    goes beyond |p0| (the trajectory checks of test_starts_outside_the_circle, same tolerances)."""
    p0 = np.array([x0, 0.5 * x0 * x0 - 1.0])
    assert np.hypot(*p0) > 1.0
    plan = plan_drift(p0)
    traj = trajectory_nd(p0, plan.v0, np.linspace(0.0, plan.drift_time, 4001))
    assert np.allclose(traj[-1], WELL, atol=END_TOL)
    assert np.hypot(traj[:, 0], traj[:, 1]).max() <= np.hypot(*p0) + INSIDE_TOL


# ----------------------------------------------------------------------------- convergence

def simulate_ideal(ctl, hours=6.0, dv_factor=1.0, seed=11):
    """Constant lateral acceleration, perfect knowledge, 1 s ticks; a command is executed one
    delay later, scaled by `dv_factor` (the realised/commanded ratio, e.g. a mass error).
    Returns the burn ticks and reasons."""
    a_mag = 15.2e-6
    rng = np.random.default_rng(seed)
    ang = rng.uniform(0, 2 * np.pi)
    a = a_mag * np.array([math.cos(ang), math.sin(ang)])
    p = np.array([0.3, -0.2])
    v = np.array([2e-3, -1e-3])
    pending = None
    burns = []
    for k in range(int(hours * 3600)):
        if pending is not None:
            v = v + dv_factor * pending
            pending = None
        cmd, reason, diags = ctl.step(estimate(p, v, a, t_s=float(k)))
        if cmd.is_burn:
            pending = cmd.delta_v[:2]
            burns.append((k, reason))
            assert diags[0].message == 'burn'
        p = p + v + 0.5 * a
        v = v + a
        assert np.hypot(*p) < 1.0
    return burns, 4.0 * math.sqrt(0.7 / a_mag)


def test_calibration_learns_the_delta_v_scale():
    """Every burn realises 4 % more than commanded (a 50 kg mass error): without calibration (the
    seeds' controller, the default) the throws overshoot, here into a cycle of correction burns at
    the outer threshold; with `calibration.enabled` (beyond the seeds) the scale is learnt and the
    drifts return to 4√(R/a), all nominal."""
    assert controller().config.calibration_enabled is False
    burns, ideal = simulate_ideal(controller(), dv_factor=1.04)
    drifts = np.diff([b[0] for b in burns])
    assert not np.all(np.abs(drifts[-5:] - ideal) / ideal < 0.02)
    assert any(b[1] == BurnReason.OUTER for b in burns[-10:])
    ctl = controller(**{'calibration.enabled': True})
    burns, ideal = simulate_ideal(ctl, dv_factor=1.04)
    drifts = np.diff([b[0] for b in burns])
    assert ctl.dv_scale == pytest.approx(1.04, abs=0.002)
    assert np.all(np.abs(drifts[-5:] - ideal) / ideal < 0.01), drifts
    assert all(b[1] == BurnReason.INNER for b in burns[-10:])


def _calibrating_run(kill_at: int | None, restore: bool, hours: float = 3.0):
    """`simulate_ideal`'s loop (4 % long burns, calibration on) whose controller is replaced at
    tick `kill_at` by a new one, restored (or not) from what it published: the values of its last
    `state` event and the time of its last `burn` diagnostic. Returns the burns (tick, dv_scale
    published with each) and the final scale."""
    a = 15.2e-6 * np.array([0.6, 0.8])
    p, v = np.array([0.3, -0.2]), np.array([2e-3, -1e-3])
    ctl = controller(**{'calibration.enabled': True})
    pending, burns, state, last_burn = None, [], {}, None
    for k in range(int(hours * 3600)):
        if k == kill_at:
            ctl = controller(**{'calibration.enabled': True})
            if restore:
                ctl.restore({**state, 'last_burn_s': json.dumps(last_burn)})
        if pending is not None:
            v, pending = v + 1.04 * pending, None
        cmd, _, diags = ctl.step(estimate(p, v, a, t_s=float(k)))
        for d in diags:
            if d.message == 'state':
                state = dict(d.values)
            elif d.message == 'burn':
                last_burn = k
                burns.append((k, d.values['dv_scale']))
        if cmd.is_burn:
            pending = cmd.delta_v[:2]
        p, v = p + v + 0.5 * a, v + a
    return burns, ctl.dv_scale


def test_a_restored_controller_calibrates_as_the_one_that_lived():
    lived, scale = _calibrating_run(None, False)
    (b1, _), (b2, _) = lived[:2]
    # killed with a calibration pending (between a burn and its measurement 300 s later), and
    # with none pending: the restored controller decides exactly as the one that lived
    for kill_at in (b2 + 100, b2 + 400):
        assert _calibrating_run(kill_at, True) == (lived, scale), kill_at
    # a fresh one forgets the scale (and the measurement it had pending)
    assert _calibrating_run(b2 + 100, False)[0] != lived


def test_restore_refuses_what_is_not_a_controller_state():
    """`restore` raises ValueError for a pending calibration that is not 5 numbers and for any
    non-finite value, wherever it sits (scale, last burn time, pending calibration): its contract."""
    for state in ({'last_burn_s': 'null', 'dv_scale': '1.0', 'calibrating': '[1.0, 2.0]'},
                  {'last_burn_s': 'null', 'dv_scale': 'NaN'},
                  {'last_burn_s': 'Infinity'},
                  {'last_burn_s': 'NaN', 'dv_scale': '1.0'},
                  {'last_burn_s': '5.0', 'calibrating': '[300.0, NaN, 0.0, 0.01, 0.0]'},
                  {'last_burn_s': '5.0', 'calibrating': '[300.0, 0.0, 0.0, 0.01, Infinity]'}):
        with pytest.raises(ValueError, match='not a controller state'):
            controller().restore(state)


def test_restored_last_burn_time_holds_off_the_next_burn():
    """The last burn's time alone (what a `burn` diagnostic gives) restores the minimum burn
    interval: with a burn 5 s before a burn-worthy estimate (interval 10 s) nothing fires, 10 s
    after it fires; a null or missing time means "never burnt" and it fires at once. The scale
    not given is the nominal 1: the command equals that of a controller that never ran (same
    estimate, same code, so equal to the last bit)."""
    p, v = (0.0, -0.8), (0.0, -1e-3)
    reference = controller().step(estimate(p, v, A, t_s=105.0))[0]
    assert reference.is_burn
    ctl = controller()
    ctl.dv_scale = 1.1
    ctl.restore({'last_burn_s': '95.0'})
    assert not ctl.step(estimate(p, v, A, t_s=100.0))[0].is_burn
    cmd = ctl.step(estimate(p, v, A, t_s=105.0))[0]
    assert cmd.is_burn and np.array_equal(cmd.delta_v, reference.delta_v)
    for state in ({'last_burn_s': 'null'}, {}):
        ctl = controller()
        ctl.restore(state)
        assert ctl.step(estimate(p, v, A, t_s=105.0))[0].is_burn, state


def test_repeated_drifts_converge_to_vertical():
    """Ideal constant-acceleration dynamics, perfect knowledge, 1 s ticks, the command executed
    exactly one delay later: the drift times between burns converge to 4√(R/a) within 2 %, all
    nominal (inner-threshold) burns."""
    ctl = controller()
    burns, ideal = simulate_ideal(ctl)
    drifts = np.diff([b[0] for b in burns])
    assert len(drifts) >= 15
    assert np.all(np.abs(drifts[-10:] - ideal) / ideal < 0.02), (drifts, ideal)
    assert all(b[1] == BurnReason.INNER for b in burns[3:])
    assert ctl.dv_scale == pytest.approx(1.0, abs=1e-9)


# ----------------------------------------------------------------------------- thresholds

A = np.array([0.0, -15.2e-6])      # acceleration "down" (−y)


@pytest.mark.parametrize('p, v, expected', [
    ((0.0, -0.8), (0.0, -1e-3), BurnReason.INNER),       # acceleration side, outward
    ((0.6, -0.5), (1e-3, -1e-3), BurnReason.INNER),
    ((0.0, 0.8), (0.0, 1e-3), BurnReason.NONE),          # top half: small overshoot tolerated
    ((0.8, 0.05), (1e-3, 0.0), BurnReason.NONE),         # side, just above the horizontal
    ((0.0, -0.8), (0.0, 1e-3), BurnReason.NONE),         # moving inward
    ((0.0, -0.6), (0.0, -1e-3), BurnReason.NONE),        # inside the inner threshold
    ((0.0, 0.95), (0.0, 1e-3), BurnReason.OUTER),        # beyond the outer threshold, outward
    ((0.95, 0.0), (1e-3, 0.0), BurnReason.OUTER),
    ((0.0, 0.95), (0.0, -1e-3), BurnReason.NONE),        # beyond but coming back
])
def test_threshold_logic(p, v, expected):
    # Positions are at thrust time: the command delay's motion is removed from the estimate.
    d = 1.0
    p_now = np.array(p) - np.array(v) * d + 0.5 * A * d * d
    v_now = np.array(v) - A * d
    cmd, reason, diags = controller().step(estimate(p_now, v_now, A))
    assert reason == expected
    assert cmd.is_burn == (expected != BurnReason.NONE)
    if cmd.is_burn:
        (diag,) = diags
        assert diag.level == Level.OK and diag.name == 'deadband_controller' and diag.message == 'burn'
        assert diag.values['reason'] == ('inner' if expected == BurnReason.INNER else 'outer')
        assert set(diag.values) >= {'reason', 'lateral_dv_mps', 'longitudinal_dv_mps', 'radius_m', 'planned_drift_s'}
        assert float(diag.values['radius_m']) == pytest.approx(np.hypot(*p), rel=1e-5)
    else:
        assert diags == []


def test_plans_from_thrust_time_state():
    """At r = 0.695 m moving outward at 6 mm/s the threshold is crossed only at thrust time; the
    commanded Δv makes the thrust-time velocity equal the planned one.

    Independent reference: on the line x = 0 through the well the plan is the vertical throw
    whose apex is the top of the targeting circle (the tangent point φ = 0), so from the
    thrust-time height y_t the velocity is v0 = (0, √(2a(R − y_t))) (energy), and the drift is the
    rise v0/a plus the fall from +R to the well at −R, √(4R/a). The start is 1 s of motion ahead
    of the estimate, p_t = p + v·1 s + ½a·(1 s)², v_t = v + a·1 s (constant acceleration: exact).
    Tolerance: double-precision roots of the targeting quartic, ~1e-9 relative."""
    ctl = controller()
    p, v = np.array([0.0, -0.695]), np.array([0.0, -6e-3])
    cmd, reason, (diag,) = ctl.step(estimate(p, v, A))
    assert reason == BurnReason.INNER
    a, R = 15.2e-6, 0.7
    y_t = p[1] + v[1] + 0.5 * A[1]
    vy_t = v[1] + A[1]
    v0 = math.sqrt(2.0 * a * (R - y_t))
    assert cmd.delta_v[0] == pytest.approx(0.0, abs=1e-12)
    assert cmd.delta_v[1] == pytest.approx(v0 - vy_t, rel=1e-9)
    assert float(diag.values['planned_drift_s']) == pytest.approx(v0 / a + math.sqrt(4.0 * R / a), rel=1e-5)
    # The shorthand: from just below the well v0 ≈ 2√(aR).
    assert v0 == pytest.approx(2.0 * math.sqrt(a * R), rel=0.01)



def test_plans_from_the_thrust_time_state_of_any_delay_and_direction():
    """As test_plans_from_thrust_time_state, with a 2.5 s command delay (where ·d and /d differ)
    and the acceleration tilted (both lateral components non-zero), a longitudinal speed above a
    small deadzone and a longitudinal acceleration. Independent reference: along the line through
    the well the plan is the vertical throw, s_t = s + u d + ½a d², u_t = u + a d (constant
    acceleration, exact), v0 = √(2a(R + s_t)) against the acceleration, so the command is
    −(v0 + u_t)·down; the longitudinal rate damping opposes v_z + a_z d in full (the cap, half the
    lateral Δv, does not bind). Tolerance: the targeting quartic's ~1e-9 relative."""
    d, a, R = 2.5, 15.2e-6, 0.7
    down = np.array([0.6, -0.8])
    s, u, vz, az = 0.69, 6e-3, 1e-3, 1e-4
    ctl = controller(command_delay_s=d, rate_deadzone_mps=1e-4)
    est = estimate(s * down, u * down, a * down, vz=vz, az=az)
    cmd, reason, (diag,) = ctl.step(est)
    assert reason == BurnReason.INNER
    s_t, u_t = s + u * d + 0.5 * a * d * d, u + a * d
    v0 = math.sqrt(2.0 * a * (R + s_t))
    assert np.allclose(cmd.delta_v[:2], -(v0 + u_t) * down, rtol=1e-9, atol=0.0)
    assert cmd.delta_v[2] == pytest.approx(-(vz + az * d), rel=1e-12)
    assert float(diag.values['planned_drift_s']) == pytest.approx(v0 / a + math.sqrt(4.0 * R / a), rel=1e-5)


@pytest.mark.parametrize('p, v, a, expected', [
    ((0.0, -0.8), (1e-3, 0.0), A, BurnReason.NONE),             # p·v = 0: not moving outward
    ((0.0, 0.9), (0.0, 1e-3), A, BurnReason.NONE),              # r = outer threshold: not beyond
    ((0.0, -0.7), (0.0, -1e-3), A, BurnReason.NONE),            # r = inner threshold: not beyond
    ((0.8, 0.0), (1e-3, 0.0), A, BurnReason.NONE),              # p·a = 0: not on the acceleration side
    ((0.75, -0.05), (1e-3, 0.0), (2e-6, 15e-6), BurnReason.INNER),   # p·a = 0.75e-6 > 0
])
def test_thresholds_are_strict(p, v, a, expected):
    """The burn conditions are strict inequalities (moving outward p·v > 0, beyond a threshold
    r > r_thr, on the acceleration side p·a > 0), checked at exact boundary values with no
    command delay (so that the estimate is the thrust-time state, bit for bit)."""
    cmd, reason, _ = controller(command_delay_s=0.0).step(estimate(p, v, a))
    assert reason == expected and cmd.is_burn == (expected != BurnReason.NONE)


def test_burn_and_state_events_are_stamped_with_the_estimate():
    """The command, the burn diagnostic and the `state` events carry the estimate's stamp, level
    OK and the controller's name; the state's last_burn_s is null before any burn and then the
    burn tick's time; with calibration on the measurement comes exactly `calibration.delay_s`
    after thrust start (burn at 100 s, thrust 101 s, measured at 401 s, not a tick earlier or
    later)."""
    ctl = controller(**{'calibration.enabled': True})
    assert json.loads(ctl.state_diagnostic(7).values['last_burn_s']) is None
    est = estimate((0.0, -0.8), (0.0, -1e-3), A, t_s=100.0)
    cmd, _, diags = ctl.step(est)
    assert cmd.is_burn and cmd.stamp_ns == est.stamp_ns
    assert [d.message for d in diags] == ['burn', 'state']
    for d in diags:
        assert (d.stamp_ns, d.level, d.name) == (est.stamp_ns, Level.OK, 'deadband_controller')
    assert json.loads(diags[1].values['last_burn_s']) == 100.0
    measured_at = []
    for k in range(101, 420):
        e = estimate((0.1, 0.1), (0.0, 0.0), A, t_s=float(k))
        for d in ctl.step(e)[2]:
            assert d.message == 'state' and d.stamp_ns == e.stamp_ns and d.level == Level.OK
            assert d.name == 'deadband_controller'
            measured_at.append(k)
    assert measured_at == [401]


def test_disabled_and_min_interval():
    p, v = (0.0, -0.8), (0.0, -1e-3)
    cmd, reason, diags = controller(enabled=False).step(estimate(p, v, A))
    assert not cmd.is_burn and reason == BurnReason.NONE and diags == []
    ctl = controller(min_burn_interval_s=10.0)
    assert ctl.step(estimate(p, v, A, t_s=100.0))[0].is_burn
    assert not ctl.step(estimate(p, v, A, t_s=105.0))[0].is_burn
    assert ctl.step(estimate(p, v, A, t_s=110.0))[0].is_burn


def test_one_command_per_tick_with_stamp():
    ctl = controller()
    for t in (0.0, 1.0, 2.0):
        est = estimate((0.1, 0.1), (0.0, 0.0), A, t_s=t)
        cmd, reason, diags = ctl.step(est)
        assert cmd.stamp_ns == est.stamp_ns and not cmd.is_burn and cmd.delta_v.shape == (3,)


def test_non_finite_estimate_never_burns():
    est = estimate((0.0, -0.8), (0.0, -1e-3), A)
    est.velocity[0] = np.nan
    cmd, reason, diags = controller().step(est)
    assert not cmd.is_burn and np.isfinite(cmd.delta_v).all()
    assert diags[0].level == Level.ERROR and diags[0].message == 'rejected /gnc/estimate: non-finite'
    assert reason == BurnReason.NONE and cmd.stamp_ns == est.stamp_ns
    assert (diags[0].stamp_ns, diags[0].name) == (est.stamp_ns, 'deadband_controller')
    assert diags[0].values == {'topic': '/gnc/estimate', 'reason': 'non-finite', 'rejected_total': '1'}


def test_rejections_are_counted():
    """`rejected_total` counts every rejected estimate of the run (not a constant)."""
    ctl = controller()
    bad = estimate((0.0, -0.8), (0.0, -1e-3), A)
    bad.acceleration[1] = np.inf
    totals = [ctl.step(bad)[2][0].values['rejected_total'] for _ in range(3)]
    assert ctl.step(estimate((0.1, 0.1), (0.0, 0.0), A))[2] == []
    assert totals == ['1', '2', '3'] and ctl.rejected_total == 3


# ----------------------------------------------------------------------------- longitudinal

def test_rate_damping_rules():
    assert rate_damping_dv(0.15, 0.01, 0.1, 0.5) == pytest.approx(-0.005)     # capped, opposing
    assert rate_damping_dv(-0.15, 0.01, 0.1, 0.5) == pytest.approx(0.005)
    assert rate_damping_dv(0.05, 0.01, 0.1, 0.5) == 0.0                        # inside the deadzone
    assert rate_damping_dv(0.1, 0.01, 0.1, 0.5) == 0.0                         # at its edge: not beyond
    assert rate_damping_dv(0.15, 0.0, 0.1, 0.5) == 0.0                         # no lateral burn
    assert rate_damping_dv(0.101, 1.0, 0.1, 0.5) == pytest.approx(-0.101)      # cap not binding


def test_controller_longitudinal_only_with_lateral_burn():
    ctl = controller()
    # Longitudinal speed above the deadzone but no lateral burn: nothing.
    cmd, _, _ = ctl.step(estimate((0.1, 0.0), (0.0, 0.0), A, vz=0.3))
    assert not cmd.is_burn
    # With a lateral burn: opposing v_z at thrust time, 50 % of the lateral Δv.
    cmd, _, diags = ctl.step(estimate((0.0, -0.8), (0.0, -1e-3), A, vz=0.3, az=11e-6))
    lat = np.hypot(*cmd.delta_v[:2])
    assert cmd.delta_v[2] == pytest.approx(-0.5 * lat)
    assert float(diags[0].values['longitudinal_dv_mps']) == pytest.approx(cmd.delta_v[2], rel=1e-6)
    cmd, _, _ = controller().step(estimate((0.0, -0.8), (0.0, -1e-3), A, vz=-0.05))
    assert cmd.delta_v[2] == 0.0


# ----------------------------------------------------------------------------- configuration

@pytest.mark.parametrize('overrides, key', [
    ({'inner_threshold_m': 0.9, 'outer_threshold_m': 0.9}, 'inner_threshold_m'),
    ({'outer_threshold_m': 1.1}, 'outer_threshold_m'),
    ({'targeting_radius_m': 0.95}, 'targeting_radius_m'),
    ({'min_burn_interval_s': 1.0}, 'min_burn_interval_s'),
])
def test_cross_field_checks(overrides, key):
    with pytest.raises(ParameterError) as e:
        ControllerConfig.from_params(validate(CONTROLLER_PARAMS, overrides))
    assert e.value.key == key


@pytest.mark.parametrize('p', [(0.3, 0.4), (-0.5, 0.1), (0.0, 0.0)])
def test_plan_without_acceleration_knowledge_falls_to_the_nearest_boundary(p):
    """With a zero acceleration estimate the current direction is taken as "down" (the well is the
    nearest boundary point, straight out from the centre; below the well from the centre) and the
    acceleration as `min_accel_mps2`. Independent reference: the vertical throw along that line,
    away from the well, whose apex is the far side of the targeting circle: speed
    √(2a(R + |p|)) (energy), drift v/a + √(4R/a) (rise, then the fall across the diameter)."""
    ctl = controller()
    a, R = ctl.config.min_accel_mps2, ctl.config.targeting_radius_m
    p = np.array(p)
    r = float(np.hypot(*p))
    down = p / r if r > 0 else np.array([0.0, -1.0])
    v0, drift = ctl.plan_lateral(p, np.zeros(2))
    speed = math.sqrt(2.0 * a * (R + r))
    assert np.allclose(v0, -speed * down, rtol=1e-9, atol=1e-15)
    assert drift == pytest.approx(speed / a + math.sqrt(4.0 * R / a), rel=1e-9)
