"""Flat-plate SRP against the textbook normal/tangential form, the prescribed attitude against
its definition, and the parameter table."""
import math

import numpy as np
import pytest

from starshade_env.attitude import PrescribedAttitude
from starshade_env.config import PARAMS, EnvConfig, default_config
from starshade_env.environment import Environment
from starshade_env.ephemeris import AU_M, SUN, direct_states
from starshade_env.srp import flat_plate_force, plate_acceleration
from starshade_msgs_py.params import ParameterError, validate

AREA = math.pi * 25 + 24 * 10.66
P = 4.56e-6


def textbook(theta, r=AU_M, ca=0.92, cs=0.04, cd=0.04):
    """(normal, tangential) force on a flat plate lit at angle θ from its normal (Wertz, Spacecraft
    Attitude Determination and Control, eq. 17-12 written in the normal/tangential split):
    F_n = −P A [(1 + c_s) cos²θ + (2/3) c_d cos θ] (into the plate), F_t = −P A (1 − c_s) cos θ sin θ
    (away from the Sun along the plate)."""
    p = P * (AU_M / r) ** 2
    c, s = math.cos(theta), math.sin(theta)
    return -p * AREA * ((1 + cs) * c * c + 2 / 3 * cd * c), -p * AREA * (ca + cd) * c * s


@pytest.mark.parametrize('deg', [0.0, 30.0, 43.5, 60.0, 89.0, 90.0, 120.0])
def test_flat_plate_matches_the_textbook_split(deg):
    th = math.radians(deg)
    n = np.array([0.0, 0.0, 1.0])
    # plate -> Sun; exactly in the plate's plane for 90°
    sun = 0.98 * AU_M * (np.array([1.0, 0.0, 0.0]) if deg == 90.0 else np.array([math.sin(th), 0.0, math.cos(th)]))
    f = flat_plate_force(sun, n, AREA, 0.04, 0.04, P)
    lit = abs(th) if deg <= 90 else math.pi - th                           # the far face is lit
    fn, ft = textbook(lit, r=0.98 * AU_M)
    sign = 1.0 if deg <= 90 else -1.0
    assert f[2] == pytest.approx(sign * fn, rel=1e-12, abs=1e-18)
    assert f[0] == pytest.approx(ft, rel=1e-12, abs=1e-18)
    assert f[1] == 0.0
    fast = plate_acceleration(*sun, *n, P * AU_M ** 2 * AREA, 0.04, 0.04)
    assert np.allclose(fast, f, rtol=1e-12, atol=1e-22)
    if deg == 90.0:
        assert np.all(f == 0.0)


def test_environment_srp_is_the_flat_plate_on_the_true_attitude():
    env = Environment(default_config(), np.random.default_rng(0))
    for _ in range(7):
        env.step(None)
    tr = env.truth()
    q = tr.attitude.quaternion
    x, y, z, w = q
    normal = np.array([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)])   # R ẑ_B
    srp = env.acceleration_breakdown()['srp_starshade'] * env.mass_kg
    sun_icrf = direct_states(env.epoch_tdb_jd, [7.0])[0][0, SUN] - tr.telescope.position
    sun_vec = env.formation_frame_icrf @ sun_icrf - tr.relative.position           # starshade -> Sun, F
    s_hat = sun_vec / np.linalg.norm(sun_vec)
    theta = math.acos(abs(normal @ s_hat))
    fn, ft = textbook(theta, r=np.linalg.norm(sun_vec))
    lit_n = normal if normal @ s_hat > 0 else -normal
    t_hat = (s_hat - (s_hat @ lit_n) * lit_n) / np.linalg.norm(s_hat - (s_hat @ lit_n) * lit_n)
    assert np.allclose(srp, fn * lit_n + ft * t_hat, rtol=1e-10, atol=0)
    assert srp @ s_hat < 0 and 30.0 < math.degrees(theta) < 60.0      # pushed away from the Sun


def test_attitude_quaternion_matrix_rates_and_cone():
    att = PrescribedAttitude(math.radians(2), math.radians(1), math.radians(4), 0.3, -1.1)
    for t in (0.0, 0.5, 17.25, 3600.0):
        r = att.matrices(t)
        x, y, z, w = att.quaternion(t)
        rq = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                       [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                       [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
        assert np.allclose(r, rq, atol=1e-14)
        assert np.allclose(r @ r.T, np.eye(3), atol=1e-14) and np.linalg.det(r) == pytest.approx(1.0)
        axis = r[:, 2]
        assert math.degrees(math.acos(-axis[2])) == pytest.approx(1.0, abs=1e-9)    # 1° off −LOS
        assert np.allclose(att.spin_axes(t)[0], axis, atol=1e-15)
        # body rate from the finite-difference derivative: [ω]× = Rᵀ Ṙ
        h = 1e-4
        rd = (att.matrices(t + h) - att.matrices(t - h)) / (2 * h)
        wx = r.T @ rd
        omega = np.array([wx[2, 1], wx[0, 2], wx[1, 0]])
        assert np.allclose(omega, att.body_rate(t), atol=1e-9)
        assert att.body_rate(t)[2] == pytest.approx(math.radians(2))
    # the spin axis goes round the LOS once per 90 s at 4°/s
    a0, a1 = att.spin_axes(0.0)[0], att.spin_axes(90.0)[0]
    assert np.allclose(a0, a1, atol=1e-12)
    a_q = att.spin_axes(22.5)[0]
    assert math.degrees(math.acos(a0[:2] @ a_q[:2] / np.linalg.norm(a0[:2]) / np.linalg.norm(a_q[:2]))) == \
        pytest.approx(90.0, abs=1e-9)


def test_every_parameter_is_described_and_bounded():
    for spec in PARAMS:
        assert spec.description
        if spec.kind in ('int', 'float', 'int[]', 'float[]'):
            assert spec.minimum is not None and spec.maximum is not None, spec.name
    names = {s.name for s in PARAMS}
    for name in ('epoch_tdb_jd', 'formation.distance_m', 'formation.earth_angle_deg', 'formation.los_azimuth_mode',
                 'formation.los_azimuth_deg', 'dispersion.initial_position_offset_m',
                 'dispersion.initial_velocity_offset_mps', 'dispersion.propellant_mass_error_kg',
                 'dispersion.thrust_magnitude_bias_known', 'dispersion.thrust_magnitude_bias_unknown',
                 'dispersion.thrust_angle_bias_known_rad', 'dispersion.thrust_angle_bias_unknown_rad',
                 'thrusters.positions', 'thrusters.isp_s', 'mass.dry_kg'):
        assert name in names


def test_cross_field_checks_name_the_key():
    with pytest.raises(ParameterError) as e:
        EnvConfig.from_params(validate(PARAMS, {'srp.absorptivity': 0.5}))
    assert e.value.key == 'srp.absorptivity'
    with pytest.raises(ParameterError) as e:
        EnvConfig.from_params(validate(PARAMS, {'dispersion.propellant_mass_error_kg': -150.0}))
    assert e.value.key == 'dispersion.propellant_mass_error_kg'
    with pytest.raises(ParameterError):
        validate(PARAMS, {'formation.los_azimuth_mode': 'best'})


def test_dispersions_reach_the_truth():
    tilt = np.zeros(32)
    tilt[0] = 0.01
    cfg = default_config(**{'dispersion.initial_position_offset_m': [0.5, -0.2, 1000.0],
                            'dispersion.initial_velocity_offset_mps': [0.001, 0.002, -0.1],
                            'dispersion.propellant_mass_error_kg': 12.0,
                            'dispersion.thrust_angle_bias_unknown_rad': tilt.tolist()})
    tr = Environment(cfg, np.random.default_rng(0)).truth()
    assert tr.relative.position.tolist() == [0.5, -0.2, 38.8e6 + 1000.0]
    assert tr.relative.velocity.tolist() == [0.001, 0.002, -0.1]
    assert tr.mass_kg == 1312.0
    nominal = np.array(default_config().true_directions)
    assert math.degrees(math.acos(np.array(cfg.true_directions[0]) @ nominal[0])) == pytest.approx(
        math.degrees(0.01), rel=1e-9)
