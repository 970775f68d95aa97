"""Thruster execution: impulse size and direction, minimum on-time, delay and spin, propellant,
command validation, determinism."""
import math

import numpy as np
import pytest
from scipy.integrate import trapezoid

from starshade_env.config import default_config
from starshade_env.environment import Environment
from starshade_msgs_py.spacecraft import G0, default_geometry
from starshade_msgs_py.types import Level, ThrusterCommand

F_N, ISP, M0 = 22.0, 230.0, 1300.0
QUIET = {'thrusters.magnitude_variation_3sigma': 0.0, 'thrusters.angle_variation_3sigma_deg': 0.0,
         'thrusters.delay_3sigma_s': 0.0}
SPIN_ONLY = {**QUIET, 'attitude.axis_offset_deg': 0.0, 'attitude.precession_rate_deg_s': 0.0}
OMEGA = math.radians(2.0)


def pair(j, on_time):
    on = np.zeros(16)
    on[2 * j] = on[2 * j + 1] = on_time
    return on


def run(env, commands, steps):
    """Step `steps` ticks, giving commands {tick: on_times}; returns all diagnostics."""
    diags = []
    for _ in range(steps):
        k = env.t_ns // 1_000_000_000
        cmd = commands.get(k)
        diags += env.step(None if cmd is None else ThrusterCommand(env.t_ns, cmd))
    return diags


def burn_diags(diags):
    return [d for d in diags if d.message == 'burn executed']


def realised_dv(d):
    return np.array([float(d.values[f'delta_v_{a}_mps']) for a in 'xyz'])


def test_pair_is_torque_free_and_pushes_radially_inward():
    pos, dirs = default_geometry()
    for j in range(8):
        i = [2 * j, 2 * j + 1]
        force = F_N * dirs[i].sum(axis=0)
        torque = F_N * np.cross(pos[i], dirs[i]).sum(axis=0)
        assert np.allclose(torque, 0.0, atol=1e-12)
        az = 2 * math.pi * j / 8
        assert np.allclose(force, -2 * F_N * math.sin(math.radians(45)) * np.array([math.cos(az), math.sin(az), 0]))


@pytest.mark.parametrize('j,on_time,delay', [(0, 0.5, 1.0), (3, 0.9, 1.05), (5, 0.8, 1.5)])
def test_pair_delta_v_is_f_t_over_m_along_the_spun_radial_direction(j, on_time, delay):
    """Spin-only attitude: body axes turn at ω about z_B = −z_F, so the pair's force (−radial
    at azimuth a in B) points at F azimuth π − (a + ω τ). The realised Δv must be F_radial·t/m
    along that direction at the burn midpoint (to the ~1e-5 mass loss and chord factor), and
    exactly the brute-force integral of F(τ)/m(τ) — also for a burn spanning two steps."""
    env = Environment(default_config(**SPIN_ONLY, **{'thrusters.delay_s': delay}), np.random.default_rng(0))
    twin = Environment(default_config(**SPIN_ONLY, **{'thrusters.delay_s': delay}), np.random.default_rng(0))
    diags = run(env, {0: pair(j, on_time)}, 4)
    run(twin, {}, 4)
    burns = burn_diags(diags)
    assert len(burns) == 1
    dv = realised_dv(burns[0])
    assert float(burns[0].values['start_s']) == pytest.approx(delay)
    f_radial = 2 * F_N * math.sin(math.radians(45))
    assert np.linalg.norm(dv) == pytest.approx(f_radial * on_time / M0, rel=1e-4)
    tau_mid = delay + on_time / 2
    a_mid = 2 * math.pi * j / 8 + OMEGA * tau_mid
    assert np.linalg.norm(dv / np.linalg.norm(dv) - [-math.cos(a_mid), math.sin(a_mid), 0.0]) < 1e-7
    assert abs(dv[2]) < 1e-15
    # brute force: trapezoid over 200k points of the turning force over the decreasing mass
    tau = np.linspace(delay, delay + on_time, 200_001)
    a = 2 * math.pi * j / 8 + OMEGA * tau
    acc = f_radial / (M0 - 2 * F_N / (ISP * G0) * (tau - delay))[:, None] * np.stack(
        [-np.cos(a), np.sin(a), 0 * a], axis=1)
    assert np.allclose(dv, trapezoid(acc, tau, axis=0), rtol=0, atol=1e-12)
    # (not exact against the twin: the lighter starshade feels ~1e-5 more SRP, ~1e-11 m/s)
    assert np.allclose(env.truth().relative.velocity - twin.truth().relative.velocity, dv, rtol=0, atol=1e-10)
    dp = env.truth().relative.position - twin.truth().relative.position
    assert np.allclose(dp, trapezoid((4.0 - tau)[:, None] * acc, tau, axis=0), rtol=0, atol=1e-10)


def test_delay_and_spin_rotate_the_realised_delta_v():
    """Default coning attitude and per-burn delay jitter: the Δv azimuth in F is the pair's
    azimuth at command time turned by −ω_s·(actual delay + t_on/2) (spin about z_B ≈ −LOS), to
    within the 1° coning (≲ 0.02°)."""
    env = Environment(default_config(**{'thrusters.magnitude_variation_3sigma': 0.0,
                                        'thrusters.angle_variation_3sigma_deg': 0.0}), np.random.default_rng(3))
    on_time = 0.4
    diags = run(env, {10: pair(2, on_time), 40: pair(2, on_time)}, 45)
    burns = burn_diags(diags)
    assert len(burns) == 2
    for d, t_cmd in zip(burns, (10.0, 40.0)):
        start = float(d.values['start_s'])
        assert start != pytest.approx(t_cmd + 1.0, abs=1e-9)        # the delay jitter is there
        assert abs(start - t_cmd - 1.0) < 0.06
        dv = realised_dv(d)
        rot_cmd = env.attitude_model.matrices(t_cmd)
        at_cmd = rot_cmd @ np.array([-math.cos(math.pi / 2), -math.sin(math.pi / 2), 0.0])
        turned = math.atan2(dv[1], dv[0]) - math.atan2(at_cmd[1], at_cmd[0])
        turned = (turned + math.pi) % (2 * math.pi) - math.pi
        assert math.degrees(turned) == pytest.approx(-2.0 * (start - t_cmd + on_time / 2), abs=0.02)


def test_pulses_below_the_minimum_on_time_do_not_fire():
    env = Environment(default_config(**QUIET), np.random.default_rng(0))
    twin = Environment(default_config(**QUIET), np.random.default_rng(0))
    diags = run(env, {0: np.full(16, 0.0049)}, 3)
    run(twin, {}, 3)
    assert burn_diags(diags) == []
    assert env.truth().relative.velocity.tolist() == twin.truth().relative.velocity.tolist()
    assert env.propellant_used_kg == 0.0 and env.mass_kg == M0
    on = np.zeros(16)
    on[0], on[1] = 0.0049, 0.0051                    # only thruster 1 fires
    diags = run(env, {3: on}, 3)
    assert len(burn_diags(diags)) == 1
    assert env.propellant_used_kg == pytest.approx(F_N * 0.0051 / (ISP * G0), rel=1e-12)


def test_propellant_decreases_by_the_integrated_mass_flow_of_the_true_forces():
    bias_k, bias_u = np.zeros(16), np.zeros(16)
    bias_k[4], bias_u[4], bias_u[5] = 0.01, -0.02, 0.015
    env = Environment(default_config(**QUIET, **{'dispersion.thrust_magnitude_bias_known': bias_k.tolist(),
                                                 'dispersion.thrust_magnitude_bias_unknown': bias_u.tolist(),
                                                 'dispersion.propellant_mass_error_kg': -20.0}),
                      np.random.default_rng(0))
    assert env.mass_kg == pytest.approx(1280.0)
    on = pair(2, 0.7)
    on[9] = 0.3
    diags = run(env, {0: on, 5: on}, 8)
    forces = F_N * (1 + bias_k + bias_u)
    expected = 2 * float(forces @ on) / (ISP * G0)
    assert env.propellant_used_kg == pytest.approx(expected, rel=1e-12)
    assert env.mass_kg == pytest.approx(1280.0 - expected, rel=1e-14)
    assert sum(float(d.values['propellant_kg']) for d in burn_diags(diags)) == pytest.approx(expected, rel=1e-12)
    assert env.truth().mass_kg == env.mass_kg


def test_per_burn_variations_change_the_impulse_but_mass_bookkeeping_stays_exact():
    env = Environment(default_config(), np.random.default_rng(5))
    diags = run(env, {0: pair(1, 0.6), 3: pair(1, 0.6)}, 6)
    burns = burn_diags(diags)
    props = [float(d.values['propellant_kg']) for d in burns]
    nominal = 2 * F_N * 0.6 / (ISP * G0)
    assert props[0] != props[1]
    assert all(abs(p / nominal - 1) < 0.03 for p in props)
    assert M0 - env.mass_kg == pytest.approx(sum(props), rel=1e-12)


def test_overlapping_burns_add_up_and_keep_exact_books():
    cfg = {**SPIN_ONLY, 'thrusters.max_on_time_s': 1.5}
    env = Environment(default_config(**cfg), np.random.default_rng(0))
    twin = Environment(default_config(**cfg), np.random.default_rng(0))
    diags = run(env, {0: pair(0, 1.4), 1: pair(2, 1.4)}, 5)       # [1, 2.4] and [2, 3.4] overlap
    run(twin, {}, 5)
    burns = burn_diags(diags)
    assert [float(d.values['start_s']) for d in burns] == [1.0, 2.0]
    total = realised_dv(burns[0]) + realised_dv(burns[1])
    assert np.allclose(env.truth().relative.velocity - twin.truth().relative.velocity, total, rtol=0, atol=1e-10)
    for d in burns:
        assert np.linalg.norm(realised_dv(d)) == pytest.approx(2 * F_N * math.sin(math.radians(45)) * 1.4 / M0,
                                                               rel=1e-4)
    assert env.propellant_used_kg == pytest.approx(2 * 2 * F_N * 1.4 / (ISP * G0), rel=1e-12)


def test_a_burn_without_enough_propellant_is_not_executed():
    env = Environment(default_config(**QUIET, **{'mass.propellant_kg': 0.005}), np.random.default_rng(0))
    diags = run(env, {0: pair(0, 0.5)}, 3)
    assert [d.message for d in diags] == ['propellant exhausted: burn not executed']
    assert diags[0].level == Level.ERROR
    assert env.propellant_used_kg == 0.0 and env.mass_kg == pytest.approx(1200.005)


@pytest.mark.parametrize('on_times,why', [
    (np.zeros(15), 'shape'), (np.array([np.nan] + [0.0] * 15), 'non-finite'),
    (np.array([-0.1] + [0.0] * 15), 'negative'), (np.full(16, 0.96), 'maximum')])
def test_invalid_commands_are_rejected_and_fire_nothing(on_times, why):
    env = Environment(default_config(), np.random.default_rng(0))
    twin = Environment(default_config(), np.random.default_rng(0))
    diags = env.step(ThrusterCommand(0, on_times))
    diags += run(env, {}, 3)
    run(twin, {}, 4)
    assert len(diags) == 1 and diags[0].level == Level.ERROR and why in diags[0].values['reason']
    assert diags[0].values['topic'] == '/gnc/thruster_cmd' and diags[0].values['rejected_total'] == '1'
    assert env.truth().relative.position.tolist() == twin.truth().relative.position.tolist()
    assert env.propellant_used_kg == 0.0


def test_a_command_stamped_for_another_tick_is_rejected():
    env = Environment(default_config(), np.random.default_rng(0))
    env.step(None)
    diags = env.step(ThrusterCommand(0, pair(0, 0.5)))
    assert diags[0].level == Level.ERROR and 'stamp' in diags[0].values['reason']


def test_same_seed_same_run_bit_for_bit():
    def trajectory(seed):
        env = Environment(default_config(**{'dispersion.initial_velocity_offset_mps': [0.001, 0.0, 0.0]}),
                          np.random.default_rng(seed))
        out = []
        for k in range(30):
            cmd = pair(k % 8, 0.3) if k % 7 == 0 else None
            env.step(None if cmd is None else ThrusterCommand(env.t_ns, cmd))
            tr = env.truth()
            out.append(np.concatenate([tr.relative.position, tr.relative.velocity, tr.attitude.quaternion,
                                       [tr.mass_kg]]))
        return np.array(out)

    a, b, c = trajectory(11), trajectory(11), trajectory(12)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)
