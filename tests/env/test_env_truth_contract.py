"""The environment's stated contracts, checked from outside: what the truth of a tick carries
(its stamp, the configured attitude), what the acceleration breakdown adds up to, how
rejections, propellant exhaustion and finished burns are reported (stamp, level, node, values),
how two burns share the tank, that a burn moves the state along all three axes, how the LOS
azimuth is defined, and that the configured ephemeris grid is the one used."""
import math

import numpy as np
import pytest
from scipy.integrate import trapezoid
from scipy.spatial.transform import Rotation

from starshade_env.config import default_config
from starshade_env.environment import Environment
from starshade_env.ephemeris import EARTH, GM, MOON, SUN, EphemerisTable, direct_states, earth_moon_barycentre_state
from starshade_env.relative_dynamics import differential_gravity
from starshade_env.srp import cannonball_acceleration
from starshade_env.thrusters import ThrusterModel
from starshade_msgs_py.diagnostics import DiagMessage, rejection
from starshade_msgs_py.spacecraft import G0, default_geometry
from starshade_msgs_py.topics import GNC_THRUSTER, NODE_ENV
from starshade_msgs_py.types import NS_PER_S, Level, ThrusterCommand

F_N, ISP = 22.0, 230.0
QUIET = {'thrusters.magnitude_variation_3sigma': 0.0, 'thrusters.angle_variation_3sigma_deg': 0.0,
         'thrusters.delay_3sigma_s': 0.0}
FIXED_AZIMUTH = {'formation.los_azimuth_mode': 'fixed', 'formation.los_azimuth_deg': 30.0}


def pair(j, on_time):
    """On-times firing thruster pair j (thrusters 2j, 2j+1) for `on_time` s."""
    on = np.zeros(16)
    on[2 * j] = on[2 * j + 1] = on_time
    return on


def pair_propellant_kg(on_time):
    """Closed form: two thrusters of F_N newtons for `on_time` s at Isp: 2 F t / (Isp g0)."""
    return 2.0 * F_N * on_time / (ISP * G0)


def step_with(env, commands, steps):
    """Step `steps` ticks giving commands {tick: on_times}; returns the diagnostics per tick."""
    out = {}
    for _ in range(steps):
        k = env.t_ns // NS_PER_S
        cmd = commands.get(k)
        out[k] = env.step(None if cmd is None else ThrusterCommand(env.t_ns, cmd))
    return out


def test_truth_of_tick_k_is_stamped_k_seconds_and_carries_the_configured_attitude():
    """Every part of the truth of tick k is stamped k·1 s, and its attitude is the configured
    coning motion, read back from the quaternion alone: the spin axis (body +z in F) lies
    β = attitude.axis_offset from −ẑ_F at precession angle ψ = ψ0 + Ω_p·t (spin_axes' closed form
    (sin β cos ψ, −sin β sin ψ, −cos β)), the body's spin angle is φ = φ0 + (ω_s − Ω_p cos β)·t
    (R = Rx(π)·Rz(ψ)·Ry(β)·Rz(φ)), and the body rate is the finite difference of the attitude
    (central, h = 1 ms: truncation ~h²ω³ ≈ 1e-10 rad/s, rounding ~1e-16/h) and has
    z component ω_s. Angles to 1e-9 rad: the quaternion's rounding."""
    phases = {'attitude.spin_phase_deg': 10.0, 'attitude.precession_phase_deg': 20.0}
    cfg = default_config(**FIXED_AZIMUTH, **phases)
    env = Environment(cfg, np.random.default_rng(0))
    beta = math.radians(1.0)
    omega_p, omega_s = math.radians(4.0), math.radians(2.0)
    for k in (0, 1, 7):
        while env.t_ns < k * NS_PER_S:
            env.step(None)
        tr = env.truth()
        stamps = {tr.stamp_ns, tr.telescope.stamp_ns, tr.relative.stamp_ns, tr.relative_accel.stamp_ns,
                  tr.attitude.stamp_ns}
        assert stamps == {k * NS_PER_S}, k
        r = Rotation.from_quat(tr.attitude.quaternion).as_matrix()
        spin_axis = r[:, 2]
        assert math.acos(-spin_axis[2]) == pytest.approx(beta, abs=1e-9)
        psi = math.atan2(-spin_axis[1], spin_axis[0])
        want_psi = math.radians(20.0) + omega_p * k
        assert math.remainder(psi - want_psi, 2 * math.pi) == pytest.approx(0.0, abs=1e-9)
        rx_pi = np.diag([1.0, -1.0, -1.0])
        rz_psi = Rotation.from_euler('z', want_psi).as_matrix()
        ry_beta = Rotation.from_euler('y', beta).as_matrix()
        rz_phi = ry_beta.T @ rz_psi.T @ rx_pi.T @ r
        phi = math.atan2(rz_phi[1, 0], rz_phi[0, 0])
        want_phi = math.radians(10.0) + (omega_s - omega_p * math.cos(beta)) * k
        assert math.remainder(phi - want_phi, 2 * math.pi) == pytest.approx(0.0, abs=1e-9)
        h = 1e-3
        r_minus, r_plus = env.attitude_model.matrices(np.array([k - h, k + h]))
        skew = r.T @ (r_plus - r_minus) / (2 * h)
        rate = np.array([skew[2, 1], skew[0, 2], skew[1, 0]])
        assert np.allclose(tr.attitude.body_rate, rate, rtol=0.0, atol=1e-9)
        assert tr.attitude.body_rate[2] == pytest.approx(omega_s, abs=1e-15)


def test_acceleration_breakdown_adds_up_to_the_truth_and_negates_the_telescope_cannonball():
    """acceleration_breakdown's 'total' is the truth's non-thrust relative acceleration (to
    rounding, 1e-12 relative: the same terms summed in another order), and its
    'srp_telescope' is minus the telescope's cannonball SRP (srp.cannonball_acceleration on the
    vector to the Sun from direct DE421) rotated into F, to 1e-9 relative (the table's cubic
    Hermite Sun position, centimetres at 1.5e11 m)."""
    cfg = default_config(**FIXED_AZIMUTH)
    env = Environment(cfg, np.random.default_rng(0))
    for _ in range(3):
        env.step(None)
    tr = env.truth()
    parts = env.acceleration_breakdown()
    total = tr.relative_accel.acceleration
    assert np.allclose(parts['total'], total, rtol=1e-12, atol=0.0)
    sun = direct_states(cfg.epoch_tdb_jd, [3.0])[0][0, SUN] - tr.telescope.position
    tel_srp = cannonball_acceleration(sun[None], cfg.telescope_area_to_mass_m2_kg, cfg.telescope_srp_coefficient,
                                      cfg.pressure_1au_n_m2)[0]
    want = -(env.formation_frame_icrf @ tel_srp)
    assert np.linalg.norm(want) > 1e-8            # 1.3 × 0.008 m²/kg × 4.6e-6 Pa ≈ 5e-8 m/s²
    assert np.allclose(parts['srp_telescope'], want, rtol=1e-9, atol=0.0)


def test_rejections_are_counted_stamped_and_name_the_topic_and_the_reason():
    """Each refused command gives one ERROR from the environment node, stamped with the tick
    it arrived at, whose message is `rejection(topic, reason)` and whose values count the
    rejections so far (1, then 2)."""
    env = Environment(default_config(**FIXED_AZIMUTH), np.random.default_rng(0))
    first = env.step(ThrusterCommand(0, np.full(16, -0.1)))
    env.step(None)
    second = env.step(ThrusterCommand(0, pair(0, 0.5)))            # stamped for tick 0 at tick 2
    reasons = ['negative on-time', f'stamp 0 ns is not the current tick {2 * NS_PER_S} ns']
    for diags, stamp, reason, count in zip((first, second), (0, 2 * NS_PER_S), reasons, ('1', '2')):
        assert len(diags) == 1
        d = diags[0]
        assert (d.stamp_ns, d.level, d.name) == (stamp, Level.ERROR, NODE_ENV)
        assert d.message == rejection(GNC_THRUSTER.name, reason)
        assert d.message == f'rejected /gnc/thruster_cmd: {reason}'
        assert d.values == {'topic': '/gnc/thruster_cmd', 'reason': reason, 'rejected_total': count}


def test_propellant_exhaustion_is_reported_in_the_step_the_burn_would_start():
    """A burn the tank cannot feed (commanded at tick 0, 1 s delay, so it would start at
    exactly t = 1 s, the end of tick 0's step) is refused in the step that contains its start,
    tick 1's, with an ERROR from the environment node whose values are its start, the closed-form
    need 2·F·t/(Isp·g0) and the tank's content; nothing fires."""
    env = Environment(default_config(**FIXED_AZIMUTH, **QUIET, **{'mass.propellant_kg': 0.005}),
                      np.random.default_rng(0))
    diags = step_with(env, {0: pair(0, 0.5)}, 3)
    assert diags[0] == [] and diags[2] == []
    [d] = diags[1]
    assert (d.stamp_ns, d.level, d.name) == (NS_PER_S, Level.ERROR, NODE_ENV)
    assert d.message == 'propellant exhausted: burn not executed'
    assert set(d.values) == {'start_s', 'needed_kg', 'remaining_kg'}
    assert float(d.values['start_s']) == 1.0
    assert float(d.values['needed_kg']) == pytest.approx(pair_propellant_kg(0.5), rel=1e-12)
    assert float(d.values['remaining_kg']) == 0.005
    assert env.propellant_used_kg == 0.0


def test_a_burn_needing_exactly_the_propellant_left_empties_the_tank():
    """The tank holds exactly what the burn needs (its own Σ ṁ_i t_i, equal to the closed form
    2·F·t/(Isp·g0) to rounding): the burn is executed, not refused, and the tank ends empty to
    rounding."""
    need_cfg = default_config(**FIXED_AZIMUTH, **QUIET)
    need = ThrusterModel(need_cfg).schedule(0.0, pair(3, 0.4), np.random.default_rng(0)).total_propellant_kg
    assert need == pytest.approx(pair_propellant_kg(0.4), rel=1e-14)
    env = Environment(default_config(**FIXED_AZIMUTH, **QUIET, **{'mass.propellant_kg': need}),
                      np.random.default_rng(0))
    diags = [d for ds in step_with(env, {0: pair(3, 0.4)}, 3).values() for d in ds]
    assert [d.message for d in diags] == [DiagMessage.BURN_EXECUTED]
    assert env.propellant_used_kg == pytest.approx(need, rel=1e-12)
    assert abs(env.propellant_remaining_kg) < 1e-15


def test_two_burns_starting_in_one_step_share_the_tank():
    """Two equal burns (commanded at ticks 0 and 1; seed 6's delay draws, 1 + 16 + 32 normals per
    burn, put both starts inside tick 1's step) and a tank of 1.5 burns: the first is executed,
    the second refused with what is left after the first (0.5 burns), and the propellant used is
    one burn's closed-form need."""
    cfg = default_config(**FIXED_AZIMUTH, **{**QUIET, 'thrusters.delay_3sigma_s': 0.5,
                                             'mass.propellant_kg': 1.5 * pair_propellant_kg(0.5)})
    env = Environment(cfg, np.random.default_rng(6))
    diags = step_with(env, {0: pair(1, 0.5), 1: pair(1, 0.5)}, 4)
    assert diags[0] == []
    refused = [d for d in diags[1] if d.level == Level.ERROR]
    executed = [d for ds in diags.values() for d in ds if d.message == DiagMessage.BURN_EXECUTED]
    assert len(refused) == 1 and len(executed) == 1
    starts = float(executed[0].values['start_s']), float(refused[0].values['start_s'])
    assert 1.0 < starts[0] < 2.0 and 1.0 < starts[1] < 2.0       # both start in tick 1's step
    assert float(refused[0].values['remaining_kg']) == pytest.approx(0.5 * pair_propellant_kg(0.5), rel=1e-12)
    assert env.propellant_used_kg == pytest.approx(pair_propellant_kg(0.5), rel=1e-12)


def test_a_burn_on_the_coning_body_moves_position_and_velocity_along_all_three_axes():
    """Default coning (1° cone, 4°/s precession): a pair's radial push leaves the F xy-plane,
    so the burn has a z part. The state change against a twin without the burn must equal, on
    every axis, the brute-force integrals (trapezoid, 200 001 points, error ~1e-15) of
    R(τ)·F/m(τ) for the velocity and of (t_end − τ)·R(τ)·F/m(τ) for the position, R from the
    attitude model, F from the default geometry, m decreasing by the closed-form mass flow;
    to 1e-10 (the lighter starshade's extra SRP over 3 s, ~1e-11), the z position to the
    resolution of its 3.88e7 m."""
    cfg = default_config(**FIXED_AZIMUTH, **QUIET)
    env, twin = (Environment(cfg, np.random.default_rng(0)) for _ in range(2))
    on_time, j, end = 0.7, 0, 4.0
    step_with(env, {0: pair(j, on_time)}, int(end))
    step_with(twin, {}, int(end))
    _, dirs = default_geometry()
    f_body = F_N * dirs[[2 * j, 2 * j + 1]].sum(axis=0)
    tau = np.linspace(1.0, 1.0 + on_time, 200_001)
    mass = env.config.dry_mass_kg + env.config.propellant_kg - 2 * F_N / (ISP * G0) * (tau - 1.0)
    acc = (env.attitude_model.matrices(tau) @ f_body) / mass[:, None]
    dv, dr = trapezoid(acc, tau, axis=0), trapezoid((end - tau)[:, None] * acc, tau, axis=0)
    assert abs(dv[2]) > 1e-2 * np.linalg.norm(dv)           # the z part is there (sin 1° ≈ 0.017)
    a, b = env.truth().relative, twin.truth().relative
    assert np.allclose(a.velocity - b.velocity, dv, rtol=0.0, atol=1e-10)
    # z is ~3.88e7 m, resolved to 7.5e-9 m: a few of its ulps there
    assert np.allclose(a.position - b.position, dr, rtol=0.0, atol=[1e-10, 1e-10, 3e-8])


def test_burn_executed_is_reported_in_the_step_it_ends_even_at_the_step_boundary():
    """A burn from 0.5 s to exactly 1.0 s (0.5 s delay, 0.5 s on-time) ends with tick 0's
    step: that step reports it, one OK 'burn executed' from the environment node stamped with
    tick 0, with the closed-form propellant; the next step reports nothing."""
    env = Environment(default_config(**FIXED_AZIMUTH, **QUIET, **{'thrusters.delay_s': 0.5}),
                      np.random.default_rng(0))
    diags = step_with(env, {0: pair(4, 0.5)}, 2)
    [d] = diags[0]
    assert (d.stamp_ns, d.level, d.name, d.message) == (0, Level.OK, NODE_ENV, DiagMessage.BURN_EXECUTED)
    assert float(d.values['start_s']) == 0.5
    assert float(d.values['propellant_kg']) == pytest.approx(pair_propellant_kg(0.5), rel=1e-12)
    assert diags[1] == []


@pytest.mark.parametrize('azimuth_deg', [0.0, 30.0, 90.0])
def test_fixed_los_azimuth_turns_the_los_from_ecliptic_north_towards_e_cross_north(azimuth_deg):
    """The documented definition of the LOS: ẑ = cos θ·ê + sin θ·(cos α·p̂ + sin α·q̂), ê the
    unit vector from the telescope to the Earth at the epoch (direct DE421), p̂ the Earth-Moon
    barycentre's orbit normal about the Sun (from its DE421 state) orthogonalised against ê,
    q̂ = ê × p̂, θ = 43.5°; and x̂ along ê's part perpendicular to ẑ. To 1e-12 (rounding)."""
    cfg = default_config(**{'formation.los_azimuth_mode': 'fixed', 'formation.los_azimuth_deg': azimuth_deg})
    env = Environment(cfg, np.random.default_rng(0))
    tel = env.truth().telescope.position
    p, _ = direct_states(cfg.epoch_tdb_jd, [0.0])
    emb_r, emb_v = earth_moon_barycentre_state(cfg.epoch_tdb_jd, 0.0)
    _, v = direct_states(cfg.epoch_tdb_jd, [0.0])
    north = np.cross(emb_r - p[0, SUN], emb_v - v[0, SUN])
    e = (p[0, EARTH] - tel) / np.linalg.norm(p[0, EARTH] - tel)
    pn = north - (north @ e) * e
    pn /= np.linalg.norm(pn)
    q = np.cross(e, pn)
    theta, alpha = math.radians(43.5), math.radians(azimuth_deg)
    los = math.cos(theta) * e + math.sin(theta) * (math.cos(alpha) * pn + math.sin(alpha) * q)
    frame = env.formation_frame_icrf
    assert np.allclose(frame[2], los, rtol=0.0, atol=1e-12)
    x = e - (e @ los) * los
    assert np.allclose(frame[0], x / np.linalg.norm(x), rtol=0.0, atol=1e-12)


def test_the_configured_ephemeris_step_is_the_grid_the_gravity_comes_from():
    """With ephemeris.step_s = 3600 s, the per-body differential gravity at t = 1800 s (mid-node)
    is that of the bodies interpolated on a 3600 s grid (EphemerisTable, then Battin's form
    at the truth's positions), to 1e-13 relative; the 360 s grid puts the Moon ~1 cm elsewhere
    there (the cubic Hermite error h⁴/384·|x⁽⁴⁾|), ~1e-11 of its term, which this tells apart."""
    cfg = default_config(**FIXED_AZIMUTH, **{'ephemeris.step_s': 3600.0})
    env = Environment(cfg, np.random.default_rng(0))
    t = 1800
    for _ in range(t):
        env.step(None)
    tr = env.truth()
    frame = env.formation_frame_icrf

    def gravity(step_s):
        bodies = EphemerisTable(cfg.epoch_tdb_jd, step_s).positions(np.array([float(t)]))[0]
        return differential_gravity((tr.telescope.position - bodies) @ frame.T, tr.relative.position, GM)

    parts = env.acceleration_breakdown()
    coarse, fine = gravity(3600.0), gravity(360.0)
    for i, name in ((SUN, 'sun'), (EARTH, 'earth'), (MOON, 'moon')):
        assert np.allclose(parts[name], coarse[i], rtol=1e-13, atol=0.0), name
    moon_gap = np.linalg.norm(fine[MOON] - coarse[MOON]) / np.linalg.norm(coarse[MOON])
    assert moon_gap > 1e-12                       # the two grids are told apart


def _lateral_at(overrides, azimuth_rad):
    """|(a_x, a_y)| of the truth's non-thrust acceleration at the epoch with the LOS azimuth fixed."""
    azimuth_deg = (math.degrees(azimuth_rad) + 180.0) % 360.0 - 180.0
    env = Environment(default_config(**overrides, **{'formation.los_azimuth_mode': 'fixed',
                                                     'formation.los_azimuth_deg': azimuth_deg}),
                      np.random.default_rng(0))
    a = env.truth().relative_accel.acceleration
    return math.hypot(a[0], a[1])


def test_worst_case_azimuth_is_the_global_maximum_of_the_truths_lateral_acceleration():
    """The documented worst case: the LOS azimuth maximising the lateral non-thrust relative
    acceleration at the epoch for the nominal attitude. With no coning (axis offset 0) the
    nominal attitude is the true one, so the maximum can be checked on the truth of
    fixed-azimuth environments alone: no 15° scan point beats it, and neither do its neighbours
    δ = 3e-7 rad either side. Near the maximum the lateral falls as ½·L''·δ² with
    L'' ≈ 1e-6 m/s²/rad² here, ~5e-20 m/s² at δ, ~50 ulps of its 6.2e-6 m/s²: a maximum found to
    the search's 1e-8 rad passes, one found to scipy's default 1e-5 rad (~1e-6 rad off) does
    not. In-plane phase 90°: the maximum lies near 180°, far from the scan's start at 0°."""
    overrides = {'attitude.axis_offset_deg': 0.0, 'orbit.inplane_phase_deg': 90.0}
    worst = Environment(default_config(**overrides), np.random.default_rng(0))
    alpha = worst.los_azimuth_rad
    best = _lateral_at(overrides, alpha)
    scan = [_lateral_at(overrides, a) for a in np.radians(np.arange(0.0, 360.0, 15.0))]
    assert best >= max(scan)
    assert best > _lateral_at(overrides, alpha - 3e-7)
    assert best > _lateral_at(overrides, alpha + 3e-7)
