"""Relative dynamics against independent facts: DE421 evaluated directly (not through the
environment's table), the naive two-body difference in extended precision, an absolute
propagation of both spacecraft, and plain kinematics."""
import math

import de421
import numpy as np
import pytest
from jplephem import Ephemeris
from scipy.integrate import solve_ivp

from starshade_env.config import default_config
from starshade_env.environment import CHUNK_S, Environment
from starshade_env.ephemeris import GM, SUN, direct_states
from starshade_env.srp import cannonball_acceleration, flat_plate_force

EPH = Ephemeris(de421)
DAY = 86400.0


def independent_differential_gravity(epoch_jd, t_s, tel_pos, frame, rho_f):
    """Σ GM_j [(r_j − r_s)/|r_j − r_s|³ − (r_j − r_t)/|r_j − r_t|³] straight from jplephem, in
    80-bit long double so that the naive difference is exact enough (the Sun's absolute pull is
    ~4000× its tidal term). Returns per-body accelerations in F, keyed by name."""
    au_km = EPH.AU
    gm_unit = (au_km * 1e3) ** 3 / DAY ** 2
    emb = EPH.position('earthmoon', epoch_jd, t_s / DAY) * 1e3
    moon_geo = EPH.position('moon', epoch_jd, t_s / DAY) * 1e3
    earth = emb - moon_geo / (1.0 + EPH.EMRAT)
    bodies = {
        'sun': (EPH.position('sun', epoch_jd, t_s / DAY) * 1e3, EPH.GMS),
        'earth': (earth, EPH.GMB * EPH.EMRAT / (1 + EPH.EMRAT)),
        'moon': (earth + moon_geo, EPH.GMB / (1 + EPH.EMRAT)),
        'venus': (EPH.position('venus', epoch_jd, t_s / DAY) * 1e3, EPH.GM2),
        'jupiter': (EPH.position('jupiter', epoch_jd, t_s / DAY) * 1e3, EPH.GM5),
    }
    rt = np.asarray(tel_pos, dtype=np.longdouble)
    rs = rt + np.asarray(frame.T @ rho_f, dtype=np.longdouble)
    out = {}
    for name, (pos, gm) in bodies.items():
        p = np.asarray(pos.ravel(), dtype=np.longdouble)
        gm = np.longdouble(gm) * np.longdouble(gm_unit)
        a = gm * ((p - rs) / np.sum((p - rs) ** 2) ** 1.5 - (p - rt) / np.sum((p - rt) ** 2) ** 1.5)
        out[name] = frame @ np.asarray(a, dtype=float)
    return out


@pytest.fixture(scope='module')
def worst():
    return Environment(default_config(), np.random.default_rng(0))


def lateral(a):
    return float(np.hypot(a[0], a[1]))


def test_worst_case_lateral_acceleration_matches_seeds_and_is_earth_dominated(worst):
    tr = worst.truth()
    earth_dist = np.linalg.norm(tr.telescope.position - direct_states(worst.epoch_tdb_jd, [0.0])[0][0, 1])
    assert earth_dist == pytest.approx(1.21e9, rel=0.01)
    a = tr.relative_accel.acceleration
    assert lateral(a) == pytest.approx(15.2e-6, rel=0.10)
    ref = independent_differential_gravity(worst.epoch_tdb_jd, 0.0, tr.telescope.position,
                                           worst.formation_frame_icrf, tr.relative.position)
    parts = worst.acceleration_breakdown()
    for name, acc in ref.items():
        # the environment's Battin form against the naive long-double difference
        assert np.allclose(parts[name], acc, rtol=1e-9, atol=1e-15), name
    assert lateral(ref['earth']) > 0.8 * lateral(a)
    assert lateral(ref['earth']) / lateral(ref['sun']) > 4.0
    srp = parts['srp_starshade'] + parts['srp_telescope']
    assert 1e-8 < lateral(srp) < 1.5e-6           # SRP is a small correction


def test_nominal_l2_lateral_acceleration():
    env = Environment(default_config(**{'orbit.ax_m': 0.0, 'orbit.az_m': 0.0}), np.random.default_rng(0))
    tr = env.truth()
    earth_dist = np.linalg.norm(tr.telescope.position - direct_states(env.epoch_tdb_jd, [0.0])[0][0, 1])
    assert 1.45e9 < earth_dist < 1.52e9
    assert lateral(tr.relative_accel.acceleration) == pytest.approx(9.3e-6, rel=0.10)
    ref = independent_differential_gravity(env.epoch_tdb_jd, 0.0, tr.telescope.position,
                                           env.formation_frame_icrf, tr.relative.position)
    assert lateral(ref['earth']) == pytest.approx(7.1e-6, rel=0.10)
    # The Sun's term against its closed-form tidal (first-order) value: for a separation ρ
    # small against the distance d, a = GM/d³ (3(d̂·ρ)d̂ − ρ), whose part perpendicular to the
    # LOS (ρ along ẑ, θ the Sun's angle from the LOS) is 3 GM |ρ| sin θ cos θ / d³. The next
    # order is ~(3/2)|ρ|/d = 4e-4 of it, hence rtol 1e-3.
    sun = EPH.position('sun', env.epoch_tdb_jd, 0.0).ravel() * 1e3 - tr.telescope.position
    d = float(np.linalg.norm(sun))
    cos_theta = float(sun @ env.formation_frame_icrf[2]) / d
    gm_sun = EPH.GMS * (EPH.AU * 1e3) ** 3 / DAY ** 2
    rho = float(np.linalg.norm(tr.relative.position))
    tidal = 3.0 * gm_sun * rho * cos_theta * math.sqrt(1.0 - cos_theta ** 2) / d ** 3
    print(f'Sun: {lateral(ref["sun"]):.5g} m/s² lateral, tidal closed form {tidal:.5g} m/s²')
    assert lateral(ref['sun']) == pytest.approx(tidal, rel=1e-3)
    assert lateral(ref['moon']) < 0.2e-6


def test_worst_case_azimuth_is_a_maximum():
    base = Environment(default_config(), np.random.default_rng(0))
    best = lateral(base.truth().relative_accel.acceleration)
    for delta in (-20.0, -2.0, 2.0, 20.0, 90.0, 180.0):
        az = np.degrees(base.los_azimuth_rad) + delta
        env = Environment(default_config(**{'formation.los_azimuth_mode': 'fixed',
                                            'formation.los_azimuth_deg': float((az + 180) % 360 - 180)}),
                          np.random.default_rng(0))
        assert lateral(env.truth().relative_accel.acceleration) <= best * (1 + 1e-12)


def test_frame_geometry(worst):
    f = worst.formation_frame_icrf
    assert np.allclose(f @ f.T, np.eye(3), atol=1e-14)
    assert np.linalg.det(f) == pytest.approx(1.0)
    tr = worst.truth()
    earth = direct_states(worst.epoch_tdb_jd, [0.0])[0][0, 1]
    e = (earth - tr.telescope.position) / np.linalg.norm(earth - tr.telescope.position)
    assert np.degrees(np.arccos(e @ f[2])) == pytest.approx(43.5, abs=1e-9)
    assert e @ f[1] == pytest.approx(0.0, abs=1e-14) and e @ f[0] > 0
    assert np.allclose(tr.relative.position, [0.0, 0.0, 38.8e6]) and np.all(tr.relative.velocity == 0.0)


def test_six_hour_coast_acceleration_is_nearly_constant():
    """Over a 6 h coast the lateral acceleration keeps its size to 1e-3 and turns by what the
    bodies' motion gives: the direction of the independent differential gravity (jplephem, long
    double) at the two telescope positions, ~0.84°. The SRP (~0.6 µm/s² of 15.5, modulated by
    ~1 % by the 1° coning) moves the total's direction by at most ~0.02° against that, hence
    abs 0.03°."""
    env = Environment(default_config(), np.random.default_rng(0))
    frame = env.formation_frame_icrf
    t0 = env.truth()
    for _ in range(6 * 3600):
        env.step(None)
    t1 = env.truth()
    a0, a1 = t0.relative_accel.acceleration, t1.relative_accel.acceleration
    g0 = sum(independent_differential_gravity(env.epoch_tdb_jd, 0.0, t0.telescope.position, frame,
                                              t0.relative.position).values())
    g1 = sum(independent_differential_gravity(env.epoch_tdb_jd, 6 * 3600.0, t1.telescope.position, frame,
                                              t1.relative.position).values())

    def turn(u, w):
        return math.degrees(abs(math.atan2(w[1], w[0]) - math.atan2(u[1], u[0])))

    size_change = abs(lateral(a1) / lateral(a0) - 1.0)
    print(f'6 h: size change {size_change:.2e}, direction {turn(a0, a1):.3f}° '
          f'(gravity alone, independent: {turn(g0, g1):.3f}°)')
    assert size_change < 1e-3
    assert turn(a0, a1) == pytest.approx(turn(g0, g1), abs=0.03)


def test_coasting_from_rest_follows_half_a_t_squared():
    env = Environment(default_config(), np.random.default_rng(0))
    p0 = env.truth().relative.position
    a0 = env.truth().relative_accel.acceleration
    t = 1200
    for _ in range(t):
        env.step(None)
    drift = env.truth().relative.position - p0
    expected = 0.5 * a0 * t * t
    # the lateral requirement; the 1° coning modulates the SRP by ~1 % at 4°/s, which is why
    # this is 1e-3 and not far tighter
    assert np.linalg.norm(drift[:2] - expected[:2]) < 1e-3 * np.linalg.norm(expected[:2])


def test_relative_propagation_matches_absolute_propagation_over_more_than_one_hour():
    """Both spacecraft integrated absolutely (DOP853, rtol 1e-13, direct jplephem, same SRP
    models), as displacements from their initial positions so that the 1.5e11 m barycentric
    coordinates do not eat the metre-level relative motion."""
    cfg = default_config(**{'dispersion.initial_velocity_offset_mps': [0.003, -0.002, 0.1],
                            'dispersion.initial_position_offset_m': [0.5, -0.3, 1.0e5]})
    env = Environment(cfg, np.random.default_rng(0))
    tr = env.truth()
    f = env.formation_frame_icrf
    rt0, vt0 = tr.telescope.position, tr.telescope.velocity
    rs0, vs0 = rt0 + f.T @ tr.relative.position, vt0 + f.T @ tr.relative.velocity
    mass = env.mass_kg
    att = env.attitude_model

    def rhs(t, y):
        p = direct_states(cfg.epoch_tdb_jd, np.array([t]))[0][0]
        out = np.empty(12)
        for i, r0 in enumerate((rt0, rs0)):
            u = y[6 * i:6 * i + 3]
            d = (r0 - p) + u
            a = -(GM / np.sum(d * d, axis=1) ** 1.5) @ d
            sun = (p[SUN] - r0) - u
            if i == 0:
                a = a + cannonball_acceleration(sun[None], cfg.telescope_area_to_mass_m2_kg,
                                                cfg.telescope_srp_coefficient, cfg.pressure_1au_n_m2)[0]
            else:
                a = a + flat_plate_force(sun, f.T @ att.spin_axes(t)[0], cfg.plate_area_m2, cfg.specular,
                                         cfg.diffuse, cfg.pressure_1au_n_m2) / mass
            out[6 * i:6 * i + 3] = y[6 * i + 3:6 * i + 6]
            out[6 * i + 3:6 * i + 6] = a
        return out

    horizon = 4000                                 # > 1 h: crosses an hourly table boundary
    sol = solve_ivp(rhs, (0.0, horizon), np.concatenate([np.zeros(3), vt0, np.zeros(3), vs0]),
                    method='DOP853', rtol=1e-13, atol=1e-9)
    assert sol.success
    for _ in range(horizon):
        env.step(None)
    rel_abs = f @ ((rs0 - rt0) + (sol.y[6:9, -1] - sol.y[0:3, -1]))
    moved = np.linalg.norm(env.truth().relative.position - tr.relative.position)
    assert moved > 300.0                           # the comparison is not trivial
    assert np.linalg.norm(env.truth().relative.position - rel_abs) < 1e-3


def test_grid_rows_converted_once_give_the_state_of_rows_converted_afresh():
    # A step's last grid row is reused as the next tick's first (not across a table chunk: the
    # next chunk's first row is its own): the state must be the one of rows converted afresh at
    # every use, bit for bit, here across the first chunk boundary.
    reusing, afresh = (Environment(default_config(), np.random.default_rng(0)) for _ in range(2))
    for _ in range(CHUNK_S + 2):
        for env in (reusing, afresh):
            env.truth()
            env.step(None)
        afresh._last_row = (-1, -1, [])       # forget the converted row
    a, b = reusing.truth().relative, afresh.truth().relative
    assert reusing.t_ns == (CHUNK_S + 2) * 10**9
    assert np.array_equal(a.position, b.position) and np.array_equal(a.velocity, b.velocity)
