"""Thrust allocator: the Δv the thrusters would realise (computed here from the on-times, the
layout with the known biases, and the true attitude over the delay and the burn) against the
command at many spin phases; torque, on-time rules, rejection of bad commands, mass bookkeeping."""
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from starshade_gnc.allocator import ThrustAllocator
from starshade_gnc.config import ALLOCATOR_PARAMS, AllocatorConfig
from starshade_msgs_py.params import ParameterError, validate
from starshade_msgs_py.spacecraft import tilted_directions
from starshade_msgs_py.types import N_THRUSTERS, NS_PER_S, Attitude, DeltaVCommand, Level

SPIN = math.radians(2.0)        # rad/s about body z
PRECESSION = math.radians(4.0)  # rad/s of the spin axis about F z
OFFSET = math.radians(1.0)      # spin axis to LOS


def allocator(**overrides) -> ThrustAllocator:
    return ThrustAllocator(AllocatorConfig.from_params(validate(ALLOCATOR_PARAMS, overrides)))


def true_rotation(t, spin0, prec0) -> Rotation:
    """Prescribed attitude body→F: the spin axis, 1° off the LOS, precesses about F z; the body
    spins about its own z."""
    t = np.atleast_1d(np.asarray(t, dtype=float))[:, None]
    R = (Rotation.from_euler('z', prec0 + PRECESSION * t) * Rotation.from_euler('x', OFFSET)
         * Rotation.from_euler('z', spin0 + SPIN * t))
    return R if len(R) > 1 else R[0]


def measured_attitude(t, spin0, prec0) -> Attitude:
    """Exact attitude and body rate at t (the allocator's inputs before sensor errors)."""
    R = true_rotation(t, spin0, prec0)
    rate_b = R.inv().apply([0.0, 0.0, PRECESSION]) + np.array([0.0, 0.0, SPIN])
    return Attitude(int(round(t * NS_PER_S)), R.as_quat(), rate_b)


def realised_dv(alloc: ThrustAllocator, on_times, t_start, spin0, prec0, mass) -> np.ndarray:
    """Σ_i F_i ∫_0^{t_i} R(t_start + s) d_i ds / m, integrated with 64 midpoints per thruster,
    with the forces and directions of the true thrusters before execution errors (= the known
    biases)."""
    cfg = alloc.config
    dirs = tilted_directions(cfg.layout.directions, cfg.angle_bias_known_rad)
    forces = cfg.layout.force_n * (1.0 + cfg.magnitude_bias_known)
    total = np.zeros(3)
    for i in np.flatnonzero(on_times):
        s = (np.arange(64) + 0.5) / 64 * on_times[i]
        R = true_rotation(t_start + s, spin0, prec0)
        total += forces[i] * R.apply(dirs[i]).sum(axis=0) * (on_times[i] / 64)
    return total / mass


def check_rules(alloc, t):
    q = alloc.config.quantization_s
    assert t.shape == (N_THRUSTERS,)
    assert np.all((t == 0.0) | (t >= alloc.config.min_on_time_s))
    assert np.all(t <= alloc.config.max_on_time_s)
    assert np.allclose(t / q, np.round(t / q), atol=1e-9, rtol=0.0)


DIRECTIONS = [np.array([math.cos(a), math.sin(a), z]) for a in np.radians([0, 20, 45, 100, 200, 290])
              for z in (0.0, 0.5)] + [np.array([0.3, -0.2, -1.0])]


@pytest.mark.parametrize('biases', [False, True])
def test_realised_delta_v_over_spin_phases_with_attitude_prediction(biases):
    """`predict_attitude` (beyond the seeds): the Δv realised on the turning body matches the
    command to < 1 % and < 0.5°."""
    overrides = {'predict_attitude': True}
    if biases:
        rng = np.random.default_rng(2)
        overrides.update({'dispersion.thrust_magnitude_bias_known': rng.normal(0, 0.01 / 3, 16).tolist(),
                          'dispersion.thrust_angle_bias_known_rad': rng.normal(0, math.radians(1.0) / 3, 32).tolist()})
    alloc = allocator(**overrides)
    worst_mag, worst_ang, worst_torque = 0.0, 0.0, 0.0
    delay = alloc.config.command_delay_s
    cases = 0
    for phase in np.radians(np.arange(0, 360, 15)):
        for j, u in enumerate(DIRECTIONS):
            mag = (5e-3, 9e-3, 14e-3)[(j + int(phase * 10)) % 3]
            dv = mag * u / np.linalg.norm(u)
            t_cmd = 1000.0 + cases
            prec0 = 0.7 * phase + 1.0
            att = measured_attitude(t_cmd, phase, prec0)
            mass = alloc.mass_kg
            cmd, diags = alloc.step(DeltaVCommand(int(t_cmd * NS_PER_S), dv), att)
            t = cmd.on_times
            check_rules(alloc, t)
            assert cmd.stamp_ns == int(t_cmd * NS_PER_S)
            real = realised_dv(alloc, t, t_cmd + delay, phase, prec0, mass)
            err_mag = abs(np.linalg.norm(real) - mag) / mag
            err_ang = math.degrees(math.acos(min(1.0, real @ dv / (np.linalg.norm(real) * mag))))
            torque = float(np.linalg.norm(alloc.torque_cols @ t))
            worst_mag, worst_ang, worst_torque = max(worst_mag, err_mag), max(worst_ang, err_ang), max(worst_torque, torque)
            (d,) = diags
            assert d.message == 'allocation' and d.level == Level.OK and d.name == 'thrust_allocator'
            assert set(d.values) >= {'residual_force_n', 'residual_torque_nm', 'active_thrusters', 'propellant_kg'}
            cases += 1
    print(f'biases={biases}: {cases} allocations, worst |Δv| error {worst_mag * 100:.3f} %, direction '
          f'{worst_ang:.3f}°, angular impulse {worst_torque:.4f} N·m·s')
    assert worst_mag < 0.01
    assert worst_ang < 0.5
    # One 0.5 ms quantum of one thruster is 22 N × 5 m × 0.5 ms ≈ 0.055 N·m·s of angular impulse.
    assert worst_torque < 0.06


def test_seeds_allocator_holds_the_attitude_measured_at_command_time():
    """Default (the seeds' QPCAP, constant attitude despite spin and delay): the on-times realise
    the command exactly in the body frame measured at the command tick, so on the turning body the
    realised Δv is the command turned by the body's rotation from the command to the middle of the
    burn (closed form, to 0.3°), about 1 s × ~6°/s of this test's attitude motion."""
    alloc = allocator()
    assert alloc.config.predict_attitude is False
    att = measured_attitude(0.0, 0.3, 0.0)
    dv = np.array([0.01, 0.0, 0.0])
    mass = alloc.mass_kg
    cmd, _ = alloc.step(DeltaVCommand(0, dv), att)
    t = cmd.on_times
    held = Rotation.from_quat(att.quaternion).apply(alloc.force_cols @ t) / mass
    assert np.linalg.norm(held - dv) < 0.01 * 0.01
    delay = alloc.config.command_delay_s
    real = realised_dv(alloc, t, delay, 0.3, 0.0, mass)
    impulse = alloc.force_cols.T * t[:, None]                   # per thruster, body frame
    mid = float(np.linalg.norm(impulse, axis=1) @ (0.5 * t) / np.linalg.norm(impulse, axis=1).sum())
    turned = true_rotation(delay + mid, 0.3, 0.0).apply(true_rotation(0.0, 0.3, 0.0).inv().apply(dv))

    def angle(a, b):
        return math.degrees(math.acos(min(1.0, a @ b / (np.linalg.norm(a) * np.linalg.norm(b)))))
    assert angle(real, turned) < 0.3
    assert angle(real, dv) > 5.0
    predicted = allocator(predict_attitude=True)
    cmd2, _ = predicted.step(DeltaVCommand(0, dv), att)
    assert angle(realised_dv(predicted, cmd2.on_times, delay, 0.3, 0.0, mass), dv) < 0.5


def test_no_burn_and_rejections():
    alloc = allocator()
    att = measured_attitude(0.0, 0.0, 0.0)
    cmd, diags = alloc.step(DeltaVCommand(5, np.zeros(3)), att)
    assert not cmd.is_burn and cmd.stamp_ns == 5 and diags == []
    for dv, reason in [(np.array([np.nan, 0, 0]), 'non-finite'), (np.array([np.inf, 0, 0]), 'non-finite'),
                       (np.array([1e30, 0, 0]), 'implausible'), (np.array([0.5, 0, 0]), 'implausible')]:
        cmd, diags = alloc.step(DeltaVCommand(7, dv), att)
        assert not cmd.is_burn and np.all(cmd.on_times == 0.0)
        (d,) = diags
        assert d.level == Level.ERROR and d.message.startswith('rejected /gnc/delta_v_cmd: ' + reason)
        assert d.values['topic'] == '/gnc/delta_v_cmd'
    bad_att = Attitude(0, np.array([np.nan, 0, 0, 1.0]), np.zeros(3))
    cmd, diags = alloc.step(DeltaVCommand(9, np.array([0.01, 0, 0])), bad_att)
    assert not cmd.is_burn and diags[0].message.startswith('rejected /sensors/attitude')
    assert alloc.rejected_total == 5
    assert alloc.propellant_used_kg == 0.0


def test_tiny_delta_v_respects_minimum_on_time():
    """A Δv needing on-times below the minimum is dropped thruster by thruster, never commanded
    below 5.25 ms; what cannot be realised shows in the residual (WARN).

    References: the same command allocated without a minimum on-time (it does need thrusters
    below 5.25 ms, so the rule is exercised), and the relative impulse error recomputed here
    from the on-times (`realised_dv`, 64-midpoint integration of the rotating thrusters). The
    allocator's own residual uses the half-burn rotation model; the two agree to ~1e-4 of the
    target for ≤ 20 ms burns at 2°/s (rotation over a burn ≤ 0.04°), so 2e-3 absolute. The
    allocator predicts the attitude at thrust start here (`predict_attitude`), so that its
    residual and the one realised on the turning body describe the same burn (the seeds'
    constant-attitude allocator knowingly misses by the 2° turn over the delay)."""
    att = measured_attitude(0.0, 0.0, 0.0)
    delay = allocator().config.command_delay_s
    for mag in (1e-5, 5e-5, 2e-4):
        dv = np.array([mag, 0.0, 0.0])
        free, _ = allocator(min_on_time_s=0.0, predict_attitude=True).step(DeltaVCommand(0, dv), att)
        short = (free.on_times > 0.0) & (free.on_times < 0.00525)
        alloc = allocator(predict_attitude=True)
        mass = alloc.mass_kg
        cmd, (diag,) = alloc.step(DeltaVCommand(0, dv), att)
        check_rules(alloc, cmd.on_times)
        real = realised_dv(alloc, cmd.on_times, delay, 0.0, 0.0, mass)
        rel = float(np.linalg.norm(real - dv) / mag)
        print(f'|dv| {mag:g} m/s: free allocation {free.on_times[free.on_times > 0]} s, constrained '
              f'{cmd.on_times[cmd.on_times > 0]} s, relative impulse error {rel:.4f}')
        if mag <= 5e-5:
            assert short.any(), 'the case must need thrusters below the minimum on-time'
        assert diag.message == 'allocation'
        assert float(diag.values['relative_impulse_error']) == pytest.approx(rel, abs=2e-3)
        assert diag.level == (Level.WARN if rel > 0.01 else Level.OK)
        assert int(diag.values['active_thrusters']) == np.count_nonzero(cmd.on_times)
    # 1e-5 m/s × 1300 kg = 0.013 N·s; one thruster at the minimum on-time gives 22 N × 5.25 ms =
    # 0.116 N·s, so any burn misses the target by more than the target itself: nothing fires and
    # the whole command is the residual.
    alloc = allocator()
    cmd, (diag,) = alloc.step(DeltaVCommand(0, np.array([1e-5, 0.0, 0.0])), att)
    assert not cmd.is_burn
    assert diag.level == Level.WARN and float(diag.values['relative_impulse_error']) == pytest.approx(1.0)
    assert float(diag.values['burn_duration_s']) == 0.0 and int(diag.values['active_thrusters']) == 0
    # With no burn the residual force is the residual impulse over the 1 s tick (finite, not /0).
    assert float(diag.values['residual_force_n']) == pytest.approx(float(diag.values['residual_impulse_ns']), rel=1e-5)


def test_mass_bookkeeping_and_determinism():
    a1, a2 = allocator(), allocator()
    att = measured_attitude(10.0, 1.0, 2.0)
    m0 = a1.mass_kg
    for k in range(5):
        cmd1, d1 = a1.step(DeltaVCommand(k * NS_PER_S, np.array([0.01, -0.004, 0.002])), att)
        cmd2, _ = a2.step(DeltaVCommand(k * NS_PER_S, np.array([0.01, -0.004, 0.002])), att)
        assert np.array_equal(cmd1.on_times, cmd2.on_times)
    assert a1.mass_kg < m0
    assert m0 - a1.mass_kg == pytest.approx(a1.propellant_used_kg)


def test_propellant_per_burn_from_the_rocket_equation():
    """Propellant of a lateral burn against Δm = m|Δv| / (Isp g0) (rocket equation to first
    order; |Δv|/(Isp g0) ~ 4e-6, so the second order is negligible). Every thruster is canted 45°
    from the spin axis, so at most sin 45° of its impulse is lateral: the ratio to the ideal is
    at least 1/sin 45° = 1.414 (a physical bound, 0.5 % margin for the 1° coning that tilts the
    body's z off the LOS). With 8 azimuths 45° apart the L1-best split costs at most
    1/(sin 45° cos 22.5°) = 1.531; the QP also weighs torque and quantizes to 0.5 ms (measured
    1.495-1.553), so the upper bound is 1.6. A factor-2 error in Isp, g0 or a thruster's force
    gives 0.75 or 3.0 and fails."""
    alloc = allocator()
    isp_g0 = alloc.config.layout.isp_s * 9.80665
    for k, azimuth in enumerate(np.radians([0.0, 10.0, 22.5, 33.0, 100.0])):
        dv = 0.01 * np.array([math.cos(azimuth), math.sin(azimuth), 0.0])
        att = measured_attitude(100.0 * k, 0.0, 0.0)
        mass, used = alloc.mass_kg, alloc.propellant_used_kg
        alloc.step(DeltaVCommand(int(100.0 * k * NS_PER_S), dv), att)
        ratio = (alloc.propellant_used_kg - used) / (mass * 0.01 / isp_g0)
        print(f'azimuth {math.degrees(azimuth):.1f}°: propellant / ideal = {ratio:.4f}')
        assert 0.995 / math.sin(math.pi / 4) < ratio < 1.6


def test_cross_field_checks():
    with pytest.raises(ParameterError) as e:
        AllocatorConfig.from_params(validate(ALLOCATOR_PARAMS, {'min_on_time_s': 0.95}))
    assert e.value.key == 'min_on_time_s'


def test_rejections_report_stamp_reason_and_a_running_count():
    """Each rejected command is an ERROR of the allocator stamped with the command, naming the
    topic and reason, with the count of rejections so far."""
    alloc = allocator()
    att = measured_attitude(0.0, 0.0, 0.0)
    cases = [(DeltaVCommand(11, np.array([np.nan, 0, 0])), att, '/gnc/delta_v_cmd', 'non-finite'),
             (DeltaVCommand(12, np.array([0.2, 0, 0])), att, '/gnc/delta_v_cmd', 'implausible |dv| 0.2 m/s'),
             (DeltaVCommand(13, np.array([0.01, 0, 0])), Attitude(0, np.array([0.0, 0.0, 0.0, 1.01]), np.zeros(3)),
              '/sensors/attitude', 'invalid attitude'),
             (DeltaVCommand(14, np.array([0.01, 0, 0])), Attitude(0, att.quaternion, np.array([0.0, np.inf, 0.0])),
              '/sensors/attitude', 'invalid attitude')]
    for count, (cmd, attitude, topic, reason) in enumerate(cases, start=1):
        out, (d,) = alloc.step(cmd, attitude)
        assert out.stamp_ns == cmd.stamp_ns and not out.on_times.any()
        assert d.stamp_ns == cmd.stamp_ns and d.level == Level.ERROR and d.name == 'thrust_allocator'
        assert d.message == f'rejected {topic}: {reason}'
        assert d.values == {'topic': topic, 'reason': reason, 'rejected_total': str(count)}
    # A quaternion off unit norm by less than 1e-3 is still an attitude.
    _, (d,) = alloc.step(DeltaVCommand(15, np.array([0.01, 0, 0])),
                         Attitude(0, att.quaternion * (1 + 9e-4), att.body_rate))
    assert d.message == 'allocation'


def test_allocation_report_is_the_residual_of_the_on_times():
    """The 'allocation' diagnostic, recomputed here from the on-times and the layout: impulse
    residual |A_F t − m R(t_cmd)ᵀ Δv| (N·s), angular impulse |A_T t| (N·m·s), their ratio to the
    burn duration (N, N·m), the relative error, the active count, the propellant Σ F_i t_i /
    (Isp g0) and the mass after the burn. Rounded to the 6 digits printed."""
    alloc = allocator()
    att = measured_attitude(3.0, 0.4, 1.1)
    dv = np.array([0.006, -0.004, 0.001])
    lay = alloc.config.layout
    dirs = tilted_directions(lay.directions, alloc.config.angle_bias_known_rad)
    forces = lay.force_n * (1.0 + alloc.config.magnitude_bias_known)
    mass = alloc.mass_kg
    out, (d,) = alloc.step(DeltaVCommand(3 * NS_PER_S, dv), att)
    t = out.on_times
    target = Rotation.from_quat(att.quaternion).inv().apply(mass * dv)
    impulse = (forces[:, None] * dirs).T @ t
    angular = np.cross(lay.positions, forces[:, None] * dirs).T @ t
    res, ang, duration = np.linalg.norm(impulse - target), np.linalg.norm(angular), t.max()
    propellant = float(forces / (lay.isp_s * 9.80665) @ t)
    expected = {'residual_impulse_ns': res, 'residual_angular_impulse_nms': ang,
                'residual_force_n': res / duration, 'residual_torque_nm': ang / duration,
                'relative_impulse_error': res / np.linalg.norm(target), 'burn_duration_s': duration,
                'propellant_kg': propellant, 'mass_kg': mass - propellant}
    for key, value in expected.items():
        assert float(d.values[key]) == pytest.approx(value, rel=1e-5, abs=1e-12), key
    assert d.values['active_thrusters'] == str(np.count_nonzero(t))
    assert d.stamp_ns == 3 * NS_PER_S and d.level == Level.OK
    assert alloc.propellant_used_kg == pytest.approx(propellant, rel=1e-12)


# ----------------------------------------------------------------------------- grid, bias, prediction

def weighted_matrix(alloc: ThrustAllocator) -> np.ndarray:
    """[A_F; w A_T] (6, 16) rebuilt here from the layout, the known biases and the torque weight."""
    cfg = alloc.config
    dirs = tilted_directions(cfg.layout.directions, cfg.angle_bias_known_rad)
    cols = (cfg.layout.force_n * (1.0 + cfg.magnitude_bias_known))[:, None] * dirs
    return np.vstack([cols.T, cfg.torque_weight_m * np.cross(cfg.layout.positions, cols).T])


def residual_sq(M: np.ndarray, T: np.ndarray, target_b: np.ndarray) -> np.ndarray:
    """Squared 6-DOF residual |M t − (target, 0)|² of each row t of T."""
    r = T @ M.T - np.concatenate([target_b, np.zeros(3)])
    return (r * r).sum(axis=1)


IDENTITY = Attitude(0, np.array([0.0, 0.0, 0.0, 1.0]), np.zeros(3))


def test_predicted_attitude_is_the_measured_one_turned_by_the_body_rate():
    """`predict_attitude` over 2.5 s (not 1 s, where ×dt and /dt agree): a body spinning at a
    constant rate about its own x or z axis has turned by rate × time about that axis, composed on
    the body side of the measured attitude (closed form with Euler angles, to 1e-12)."""
    from starshade_gnc.allocator import predict_attitude
    R0 = Rotation.from_euler('zxz', [0.4, 0.1, -0.7])
    for axis, rate in (('z', np.array([0.0, 0.0, SPIN])), ('x', np.array([-0.013, 0.0, 0.0]))):
        att = Attitude(3 * NS_PER_S, R0.as_quat(), rate)
        got = predict_attitude(att, int(5.5 * NS_PER_S))
        expected = R0 * Rotation.from_euler(axis, float(rate.sum()) * 2.5)
        assert (got.inv() * expected).magnitude() < 1e-12, axis


def test_known_magnitude_biases_scale_the_thrusters():
    """With known magnitude biases b_i (force = nominal × (1 + b_i), the parameter's definition),
    the on-times realise the command in the held body frame with the biased forces: to 1 % (the
    0.5 ms quantum on ~0.1 s on-times is 0.5 %). Dividing by 1 + b or using 1 − b instead errs
    by 2b = 10 % for b = 5 %, and a mixed ±5 % set is also checked."""
    rng = np.random.default_rng(7)
    for biases in ([0.05] * N_THRUSTERS, rng.choice([-0.05, 0.05], N_THRUSTERS).tolist()):
        alloc = allocator(**{'dispersion.thrust_magnitude_bias_known': biases})
        forces = alloc.config.layout.force_n * (1.0 + np.array(biases))
        dirs = alloc.config.layout.directions
        for dv in (np.array([0.006, -0.004, 0.001]), np.array([0.0, 0.0, 0.008])):
            mass = alloc.mass_kg
            t = alloc.step(DeltaVCommand(0, dv), IDENTITY)[0].on_times
            realised = (forces[:, None] * dirs).T @ t / mass
            assert np.linalg.norm(realised - dv) < 0.01 * np.linalg.norm(dv), (biases, dv)


def test_a_single_thruster_burn_is_on_the_grid():
    """A Δv along one thruster's direction with a negligible torque weight is realised by that
    thruster alone (any other combination costs more on-time), and its on-time is still a
    multiple of the quantum: the single active thruster is quantized like any other."""
    alloc = allocator(torque_weight_m=1e-6)
    col = alloc.config.layout.force_n * alloc.config.layout.directions[0]
    dv = col * 0.1234 / alloc.mass_kg
    t = alloc.step(DeltaVCommand(0, dv), IDENTITY)[0].on_times
    assert np.flatnonzero(t).tolist() == [0]
    check_rules(alloc, t)
    assert t[0] == pytest.approx(0.1234, abs=alloc.config.quantization_s)


def test_a_saturated_burn_never_exceeds_the_longest_on_time():
    """A Δv along the spin axis too large for 0.9 s on-times saturates the thrusters that point
    that way: none is commanded beyond max_on_time_s (the quantization's upper grid point is
    capped), and the shortfall is reported (WARN)."""
    alloc = allocator()
    cmd, (diag,) = alloc.step(DeltaVCommand(0, np.array([0.0, 0.0, 0.099])), IDENTITY)
    check_rules(alloc, cmd.on_times)
    assert cmd.on_times.max() == pytest.approx(alloc.config.max_on_time_s, abs=1e-12)
    assert diag.level == Level.WARN


def test_quantization_picks_the_best_neighbouring_grid_points():
    """Exhaustive quantization (≤ 12 active thrusters): each on-time is the QP's value rounded down
    or up to the 0.5 ms grid, and the 6-DOF residual is the smallest of all 2^k such choices.
    Reference: the same QP quantized at 1 µs (its values within 1 µs of the QP's), and the 2^k
    choices enumerated here with the layout matrix rebuilt from the configuration. The minimum
    on-time is 0 so that only the quantization acts. The commands are chosen with every QP
    value > 3 µs from a grid point, so the rounding of the reference cannot change the choices."""
    q = 5e-4
    fine = allocator(min_on_time_s=0.0, quantization_s=1e-6)
    coarse = allocator(min_on_time_s=0.0)
    M = weighted_matrix(coarse)
    for dv in (np.array([0.006, -0.004, 0.001]), np.array([-0.004, 0.0, 0.012]), np.array([0.0, 0.0, 0.008])):
        t_qp = fine.step(DeltaVCommand(0, dv), IDENTITY)[0].on_times
        mass = coarse.mass_kg
        t = coarse.step(DeltaVCommand(0, dv), IDENTITY)[0].on_times
        fine.propellant_used_kg = coarse.propellant_used_kg = 0.0
        active = np.flatnonzero(t_qp)
        frac = t_qp[active] / q - np.floor(t_qp[active] / q)
        assert np.all((frac > 3e-6 / q) & (frac < 1.0 - 3e-6 / q)), 'choose another command'
        lo = np.floor(t_qp[active] / q) * q
        assert np.all(np.isclose(t[active], lo, atol=1e-12) | np.isclose(t[active], lo + q, atol=1e-12))
        assert not t[np.setdiff1d(np.arange(N_THRUSTERS), active)].any()
        bits = (np.arange(2 ** active.size)[:, None] >> np.arange(active.size)) & 1
        T = np.zeros((bits.shape[0], N_THRUSTERS))
        T[:, active] = lo + q * bits
        target = mass * dv          # identity attitude: body frame = F
        best = residual_sq(M, T, target).min()
        assert residual_sq(M, t[None], target)[0] == pytest.approx(best, rel=1e-9, abs=1e-12), dv


def test_greedy_quantization_beyond_twelve_active_thrusters():
    """Beyond 12 active thrusters quantization is a coordinate descent from plain rounding: every
    on-time is its value rounded down or up to the grid, the residual is no larger than plain
    rounding's, and no single thruster moved to its other grid point lowers it (a local minimum).
    Reference: residuals computed here from the layout. No command makes the QP use more than 12
    thrusters in practice, so the quantization is given 16 on-times directly (drawn from seed 3)."""
    alloc = allocator()
    q = alloc.config.quantization_s
    M = weighted_matrix(alloc)
    rng = np.random.default_rng(3)
    for _ in range(3):
        t_qp = rng.uniform(0.01, 0.3, N_THRUSTERS)
        target = (M @ t_qp)[:3] + rng.normal(0.0, 0.05, 3)
        t = alloc._quantize(t_qp, target)
        lo = np.floor(t_qp / q) * q
        assert np.all(np.isclose(t, lo, atol=1e-12) | np.isclose(t, lo + q, atol=1e-12))
        rounded = np.round(t_qp / q) * q
        cost = residual_sq(M, t[None], target)[0]
        assert cost <= residual_sq(M, rounded[None], target)[0] * (1 + 1e-12)
        flips = np.repeat(t[None], N_THRUSTERS, axis=0)
        idx = np.arange(N_THRUSTERS)
        flips[idx, idx] = np.where(np.isclose(t, lo, atol=1e-12), lo + q, lo)
        assert np.all(residual_sq(M, flips, target) >= cost * (1 - 1e-12))


def test_an_allocation_does_not_depend_on_earlier_commands():
    """An allocation depends only on the command, the attitude and the on-board mass: after a
    tiny command whose short thrusters were held at the minimum on-time or removed, a normal
    command gives the on-times a fresh allocator with the same mass gives (equal to 1e-12 s)."""
    att = measured_attitude(0.0, 0.0, 0.0)
    used = allocator()
    used.step(DeltaVCommand(0, np.array([5e-5, 0.0, 0.0])), att)
    fresh = allocator()
    fresh.propellant_used_kg = used.propellant_used_kg
    for dv in (np.array([-0.006, 0.004, 0.0]), np.array([0.0, 0.003, -0.002])):
        a = used.step(DeltaVCommand(NS_PER_S, dv), att)[0].on_times
        b = fresh.step(DeltaVCommand(NS_PER_S, dv), att)[0].on_times
        assert np.allclose(a, b, rtol=0.0, atol=1e-12), dv


def test_the_allocator_prints_nothing(capfd):
    """A flight node's core writes nothing to stdout/stderr on a burn (the QP solver is quiet)."""
    allocator().step(DeltaVCommand(0, np.array([0.006, -0.004, 0.001])), IDENTITY)
    out, err = capfd.readouterr()
    assert out == '' and err == ''


class _FailingAfter:
    """Fault injection: OSQP as configured, except that every solve after the first `good` ones
    ends at the iteration limit (what the allocator must survive if the solver ever gives up)."""

    def __init__(self, solver, good: int):
        self._solver, self._good = solver, good

    def update(self, **kwargs):
        self._solver.update(**kwargs)

    def solve(self, raise_error=False):
        from types import SimpleNamespace

        import osqp
        if self._good > 0:
            self._good -= 1
            return self._solver.solve(raise_error=raise_error)
        return SimpleNamespace(x=np.full(N_THRUSTERS, np.nan),
                               info=SimpleNamespace(status_val=osqp.SolverStatus.OSQP_MAX_ITER_REACHED))


@pytest.mark.parametrize('good, dv', [(0, [0.006, -0.004, 0.001]),   # the first QP fails
                                      (1, [5e-5, 0.0, 0.0])])        # a re-solve for the minimum on-time fails
def test_an_unsolved_qp_fires_nothing_and_is_reported(good, dv):
    """When the QP is not solved (injected: the iteration limit), nothing fires, no propellant is
    booked, and an ERROR 'allocation failed: QP not solved' stamped with the command names the
    topic, the reason and the running count of rejections, shared with the other rejections.
    The second case fails only the re-solves of the minimum on-time rule (its command needs
    thrusters below 5.25 ms, see test_tiny_delta_v_respects_minimum_on_time)."""
    alloc = allocator()
    att = measured_attitude(0.0, 0.0, 0.0)
    alloc.step(DeltaVCommand(1, np.array([np.nan, 0.0, 0.0])), att)          # rejection no. 1
    solver = alloc._solver
    for count in (2, 3):
        alloc._solver = _FailingAfter(solver, good)
        out, (d,) = alloc.step(DeltaVCommand(20 + count, np.array(dv)), att)
        assert out.stamp_ns == 20 + count and not out.on_times.any()
        assert (d.stamp_ns, d.level, d.name, d.message) == (20 + count, Level.ERROR, 'thrust_allocator',
                                                            'allocation failed: QP not solved')
        assert d.values == {'topic': '/gnc/delta_v_cmd', 'reason': 'qp failed', 'rejected_total': str(count)}
    assert alloc.rejected_total == 3 and alloc.propellant_used_kg == 0.0


def test_a_delta_v_at_the_plausibility_limit_is_allocated():
    """Only a Δv norm larger than max_delta_v_mps is implausible: one of exactly 0.1 m/s (its
    norm is 0.1 in floating point) is allocated."""
    alloc = allocator()
    dv = np.array([alloc.config.max_delta_v_mps, 0.0, 0.0])
    assert np.linalg.norm(dv) == alloc.config.max_delta_v_mps
    out, (d,) = alloc.step(DeltaVCommand(0, dv), IDENTITY)
    assert d.message == 'allocation' and out.is_burn


def test_on_time_limits_that_are_grid_multiples_are_reachable():
    """A minimum or maximum on-time that is itself a multiple of the quantum is a commandable
    on-time, although the division by the quantum rounds to just above (0.0035 / 0.0005 = 7.0)
    or just below the integer (0.3 / 0.0001 = 2999.9999999999995): a tiny burn holds its
    thrusters at exactly the minimum, a saturated one at exactly the maximum."""
    alloc = allocator(min_on_time_s=0.0035)
    t = alloc.step(DeltaVCommand(0, np.array([3e-5, 0.0, 0.0])), IDENTITY)[0].on_times
    check_rules(alloc, t)
    assert t[t > 0].min() == pytest.approx(0.0035, abs=1e-12)
    alloc = allocator(max_on_time_s=0.3, quantization_s=1e-4)
    t = alloc.step(DeltaVCommand(0, np.array([0.0, 0.0, 0.05])), IDENTITY)[0].on_times
    check_rules(alloc, t)
    assert t.max() == pytest.approx(0.3, abs=1e-12)
