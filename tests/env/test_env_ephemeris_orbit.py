"""Ephemeris table and telescope orbit against direct DE421 evaluation and known constants."""
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from starshade_env.config import default_config
from starshade_env.ephemeris import (
    BODIES,
    EARTH,
    GM,
    MOON,
    SUN,
    EphemerisTable,
    direct_states,
    earth_moon_barycentre_state,
)
from starshade_env.orbit import (
    TelescopeOrbit,
    l2_gamma,
    lissajous_constants,
    lissajous_initial_state,
    rotating_frame,
)
from starshade_env.relative_dynamics import differential_gravity
from starshade_env.srp import cannonball_acceleration

EPOCH = 2461406.5


def test_gravitational_parameters_are_the_known_values():
    assert GM[SUN] == pytest.approx(1.32712440e20, rel=1e-8)
    assert GM[EARTH] == pytest.approx(3.986004e14, rel=1e-6)
    assert GM[MOON] == pytest.approx(4.9028e12, rel=1e-4)
    assert GM[BODIES.index('jupiter')] == pytest.approx(1.26712767e17, rel=1e-6)


def test_interpolation_error_is_invisible_to_the_dynamics():
    """Cubic Hermite on the 360 s grid against direct jplephem at off-grid times. Direct
    jplephem itself only resolves time to ~6e-7 s (it adds days to a ~46000-day offset in
    float64), i.e. ~2 cm for a 30 km/s planet, so positions agree to a few cm; what matters is
    the differential acceleration on the starshade, which must agree to ≪ 1e-12 m/s²."""
    table = EphemerisTable(EPOCH, 360.0, span_s=3600.0)
    t = np.random.default_rng(1).uniform(0.0, 8 * 3600.0, 64)     # also exercises table growth
    interp = table.positions(t)
    direct, vel = direct_states(EPOCH, t)
    err = np.linalg.norm(interp - direct, axis=2)
    speed = np.linalg.norm(vel, axis=2)
    assert np.all(err < 2e-6 * speed + 1e-4)          # ≤ the timing resolution of jplephem itself
    telescope = lissajous_initial_state(EPOCH, 2.72e8, 3.0e8, 0.0, 0.0)[0]
    rho = np.array([3.0e7, 1.0e7, 2.2e7])
    for i in range(0, len(t), 8):
        a_i = differential_gravity(telescope - interp[i], rho, GM).sum(axis=0)
        a_d = differential_gravity(telescope - direct[i], rho, GM).sum(axis=0)
        assert np.linalg.norm(a_i - a_d) < 1e-15


def test_scalar_and_grid_evaluation():
    table = EphemerisTable(EPOCH, 360.0)
    assert table.positions(720.0).shape == (len(BODIES), 3)
    assert np.allclose(table.positions(720.0), direct_states(EPOCH, [720.0])[0][0], rtol=0, atol=0.1)
    with pytest.raises(ValueError, match=r'starts at the epoch, asked for -1\.0 s'):
        table.positions(np.array([5.0, -1.0]))


def test_default_grid_nodes_are_jplephem_every_360_s_even_far_past_the_table():
    """The default grid is the seeds' 360 s SPICE step: at its nodes the cubic Hermite returns
    the node, i.e. jplephem's own value bit for bit (the same call), also at a node 100 steps
    out, which the table must first extend to (beyond twice its end) and include."""
    table = EphemerisTable(EPOCH)
    for k in (1, 3, 100):
        t = k * 360.0
        np.testing.assert_array_equal(table.positions(t), direct_states(EPOCH, [t])[0][0])
    # and its last node, exactly at the end it covers
    end = table.end_s
    np.testing.assert_array_equal(table.positions(end), direct_states(EPOCH, [end])[0][0])


def test_l2_location_matches_the_textbook_value():
    """γ against the textbook value and, to 1e-13, against brentq on the collinear-point equation
    (a second method), for Sun-EMB and Earth-Moon; c2 = μ/γ³ + (1 − μ)/(1 + γ)³; Richardson's ω_p and κ."""
    mu = 3.040423e-6                          # Sun-(Earth+Moon)
    assert l2_gamma(mu) == pytest.approx(0.0100782, rel=1e-5)
    for m in (mu, 0.01215):                   # and the Earth-Moon system's (γ ≈ 0.1678)
        root = brentq(lambda g, m=m: (1 - m) / (1 + g) ** 2 + m / g ** 2 - (1 - m + g), 1e-4, 0.5, xtol=1e-18,
                      rtol=1e-15)
        assert l2_gamma(m) == pytest.approx(root, rel=1e-13)
    c = lissajous_constants(mu)
    gamma = c['gamma']
    assert c['c2'] == pytest.approx(mu / gamma ** 3 + (1 - mu) / (1 + gamma) ** 3, rel=1e-14)
    assert c['omega_p'] == pytest.approx(2.0570, abs=2e-4)      # Richardson: λ ≈ 2.057 for L2
    assert c['kappa'] == pytest.approx(3.1872, abs=2e-4)


def test_telescope_orbit_stays_near_l2_and_matches_a_direct_integration():
    """Near L2 at the seeds' distance from Earth, and the same trajectory as DOP853 (rtol 1e-13)
    on direct jplephem gravity plus the cannonball SRP (srp.cannonball_acceleration) of the
    default telescope, to 1 cm over an hour; the SRP alone (~5e-8 m/s²) moves it ½·a·t² ≈ 0.3 m
    in that hour, so an SRP of the wrong sign or direction fails."""
    cfg = default_config()
    r0, v0 = lissajous_initial_state(cfg.epoch_tdb_jd, cfg.orbit_ax_m, cfg.orbit_az_m, 0.0, 0.0)
    srp = (cfg.telescope_area_to_mass_m2_kg, cfg.telescope_srp_coefficient, cfg.pressure_1au_n_m2)
    orbit = TelescopeOrbit(EphemerisTable(cfg.epoch_tdb_jd), r0, v0, *srp)
    earth = direct_states(cfg.epoch_tdb_jd, [0.0, 6 * 3600.0])[0][:, EARTH]
    d0 = np.linalg.norm(orbit.states([0.0])[0, :3] - earth[0])
    d6 = np.linalg.norm(orbit.states([6 * 3600.0])[0, :3] - earth[1])
    assert d0 == pytest.approx(1.21e9, rel=0.01)
    assert abs(d6 - d0) < 1e6                  # closest approach: the distance is stationary
    emb_v = direct_states(cfg.epoch_tdb_jd, [0.0])[1][0, EARTH]
    assert 100.0 < np.linalg.norm(v0 - emb_v) < 1500.0      # Lissajous speeds: a few hundred m/s

    def rhs(t, y):
        bodies = direct_states(cfg.epoch_tdb_jd, [t])[0][0]
        d = (r0 - bodies) + y[:3]
        sun = (bodies[SUN] - r0) - y[:3]
        return np.concatenate([y[3:], -(GM / np.sum(d * d, axis=1) ** 1.5) @ d
                               + cannonball_acceleration(sun[None], *srp)[0]])

    sol = solve_ivp(rhs, (0.0, 3600.0), np.concatenate([np.zeros(3), v0]), method='DOP853', rtol=1e-13,
                    atol=1e-9)
    srp_drift = 0.5 * np.linalg.norm(cannonball_acceleration((direct_states(cfg.epoch_tdb_jd, [0.0])[0][0, SUN]
                                                              - r0)[None], *srp)) * 3600.0 ** 2
    assert srp_drift > 0.2
    assert np.linalg.norm(orbit.states([3600.0])[0, :3] - (r0 + sol.y[:3, -1])) < 0.01


def _environment(seed, ticks):
    from starshade_sim.run.scenario import load_scenario
    from starshade_sim.run.setup import prepare_run
    return prepare_run(load_scenario(), seed, ticks).environment


def _truth_trajectory(seed, ticks):
    """Telescope and relative truth of a coasting run, one row per tick."""
    env = _environment(seed, ticks)
    rows = []
    for _ in range(ticks):
        t = env.truth()
        rows.append(np.concatenate([t.telescope.position, t.telescope.velocity, t.relative.position,
                                    t.relative.velocity, t.relative_accel.acceleration]))
        env.step(None)
    return np.array(rows)


def test_shared_table_and_orbit_leave_a_run_bit_identical():
    """The process's shared ephemeris table and telescope orbit, grown by other runs in other
    pieces (one jump far past the end, another seed's run across an orbit chunk), give a run
    the very numbers fresh ones give; and they are shared."""
    from starshade_env.ephemeris import shared_table
    from starshade_env.orbit import _shared_orbit
    ticks = 3700        # crosses an orbit chunk and a table extension
    config = _environment(5, 1).config
    shared_table.cache_clear()
    _shared_orbit.cache_clear()
    fresh = _truth_trajectory(5, ticks)
    shared_table.cache_clear()
    _shared_orbit.cache_clear()
    grown = shared_table(config.epoch_tdb_jd, config.ephemeris_step_s)
    grown.positions(40000.0)        # nodes 21.. computed in one batch, not as the run extends
    _truth_trajectory(6, ticks)
    orbits = _shared_orbit.cache_info()
    again = _truth_trajectory(5, ticks)
    assert _shared_orbit.cache_info().hits > orbits.hits
    assert shared_table(config.epoch_tdb_jd, config.ephemeris_step_s) is grown
    np.testing.assert_array_equal(again, fresh)


def _emb_and_sun(t_s):
    """Earth-Moon barycentre (the mass-weighted Earth and Moon of direct_states) and Sun states."""
    p, v = direct_states(EPOCH, [t_s])
    share = GM[MOON] / (GM[EARTH] + GM[MOON])
    emb = [(1 - share) * x[0, EARTH] + share * x[0, MOON] for x in (p, v)]
    return emb, (p[0, SUN], v[0, SUN])


def test_earth_moon_barycentre_and_rotating_frame_are_the_de421_states_at_the_epoch():
    """earth_moon_barycentre_state against the mass-weighted Earth and Moon of direct_states, at
    the epoch and a day later (1 mm, 1e-9 m/s: the two DE421 routes' rounding); rotating_frame's
    R, V are the EMB's position and velocity relative to the Sun at the epoch (a second's motion
    is ~30 km), x̂ = R/|R| and ẑ along R × V."""
    for t in (0.0, 86400.0):
        (emb_r, emb_v), _ = _emb_and_sun(t)
        r, v = earth_moon_barycentre_state(EPOCH, t)
        assert np.allclose(r, emb_r, rtol=0.0, atol=1e-3) and np.allclose(v, emb_v, rtol=0.0, atol=1e-9)
    axes, rr, vv, (sun_r, sun_v) = rotating_frame(EPOCH)
    (emb_r, emb_v), (s_r, s_v) = _emb_and_sun(0.0)
    assert np.allclose(rr, emb_r - s_r, rtol=0.0, atol=1e-3)
    assert np.allclose(vv, emb_v - s_v, rtol=0.0, atol=1e-9)
    assert np.allclose(axes[0], rr / np.linalg.norm(rr), rtol=0.0, atol=1e-15)
    h = np.cross(emb_r - s_r, emb_v - s_v)
    assert np.allclose(axes[2], h / np.linalg.norm(h), rtol=0.0, atol=1e-15)


def test_lissajous_initial_state_is_richardsons_bounded_solution_in_the_rotating_frame():
    """At phases φ = 30°, ψ = 50°, the initial state taken back into the Sun-EMB rotating frame
    (kinematics: δ = r − r_sun − (1+γ)R, δv = v − v_sun − (1+γ)V − n ẑ × δ, with μ, γ from DE421's
    GMs and brentq on the collinear-point equation, R, V from direct DE421) is the linear CR3BP
    solution at τ = 0: δ = (−A_x cos φ, κA_x sin φ, A_z sin ψ) and δv/n = (A_x ω_p sin φ,
    κA_x ω_p cos φ, A_z ν cos ψ) to 1e-6; and it has no part along the real (unstable and
    stable) eigenvectors of the linearised in-plane equations, a second method for ω_p and κ."""
    ax_m, az_m, ph, ps = 2.72e8, 3.0e8, math.radians(30.0), math.radians(50.0)
    r, v = lissajous_initial_state(EPOCH, ax_m, az_m, ph, ps)
    (emb_r, emb_v), (sun_r, sun_v) = _emb_and_sun(0.0)
    big_r, big_v = emb_r - sun_r, emb_v - sun_v
    mu = (GM[EARTH] + GM[MOON]) / (GM[SUN] + GM[EARTH] + GM[MOON])
    # L2 at x = 1 − μ + γ (synodic units, primary at −μ, secondary at 1 − μ): x = (1 − μ)/(x + μ)² + μ/(x − 1 + μ)²
    gamma = brentq(lambda g: (1 - mu) / (1 + g) ** 2 + mu / g ** 2 - (1 - mu + g), 1e-4, 0.1, xtol=1e-16)
    c2 = mu / gamma ** 3 + (1 - mu) / (1 + gamma) ** 3
    x_hat = big_r / np.linalg.norm(big_r)
    z_hat = np.cross(big_r, big_v) / np.linalg.norm(np.cross(big_r, big_v))
    axes = np.array([x_hat, np.cross(z_hat, x_hat), z_hat])
    n = np.linalg.norm(np.cross(big_r, big_v)) / (big_r @ big_r)
    d = r - sun_r - (1 + gamma) * big_r
    dv = v - sun_v - (1 + gamma) * big_v - np.cross(n * z_hat, d)
    d_rot, dv_rot = axes @ d, axes @ dv / n
    a = np.array([[0, 0, 1, 0], [0, 0, 0, 1], [1 + 2 * c2, 0, 0, 2], [0, 1 - c2, -2, 0]])
    eigval, eigvec = np.linalg.eig(a)
    wp = float(np.max(np.abs(eigval.imag)))
    kappa = (wp * wp + 1 + 2 * c2) / (2 * wp)
    nu = math.sqrt(c2)
    want_d = [-ax_m * math.cos(ph), kappa * ax_m * math.sin(ph), az_m * math.sin(ps)]
    want_dv = [ax_m * wp * math.sin(ph), kappa * ax_m * wp * math.cos(ph), az_m * nu * math.cos(ps)]
    assert np.allclose(d_rot, want_d, rtol=1e-6, atol=0.0)
    assert np.allclose(dv_rot, want_dv, rtol=1e-6, atol=0.0)
    coef = np.linalg.solve(eigvec, np.array([d_rot[0], d_rot[1], dv_rot[0], dv_rot[1]]))
    real = np.abs(eigval.imag) < 1e-12
    assert np.all(np.abs(coef[real]) < 1e-6 * np.abs(coef).max())


def test_a_state_does_not_depend_on_the_times_asked_with_it():
    """orbit.states(t) for a time just inside the second hour chunk gives the same numbers
    (bit for bit) asked alone as within a grid spanning that chunk."""
    cfg = default_config()
    r0, v0 = lissajous_initial_state(cfg.epoch_tdb_jd, cfg.orbit_ax_m, cfg.orbit_az_m, 0.0, 0.0)
    orbit = TelescopeOrbit(EphemerisTable(cfg.epoch_tdb_jd), r0, v0, 0.0, 0.0, 4.56e-6)
    alone = orbit.states([3600.5])[0]
    np.testing.assert_array_equal(orbit.states(np.array([3600.25, 3600.5, 7000.0]))[1], alone)
