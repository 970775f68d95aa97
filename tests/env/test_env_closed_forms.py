"""Environment building blocks one call at a time, without an ephemeris: Battin's f(q) and the
differential gravity against the naive difference in extended precision, the plain-float
acceleration of a grid row against the array functions, RK4 against the exact solution of
constant acceleration, the cannonball SRP against its formula, and the thruster model against the
rocket equation and quadrature of the thrust on a non-rotating body (a second method).
Unit-level: milliseconds each."""
import math

import numpy as np
import pytest
from scipy.integrate import quad

from starshade_env.attitude import PrescribedAttitude
from starshade_env.config import default_config
from starshade_env.ephemeris import AU_M
from starshade_env.relative_dynamics import RelativeAccel, battin_f, differential_gravity, pack_rows
from starshade_env.srp import cannonball_acceleration, flat_plate_force
from starshade_env.thrusters import Burn, ThrusterModel
from starshade_msgs_py.spacecraft import G0
from starshade_msgs_py.types import N_THRUSTERS

GM_SUN, GM_EARTH = 1.32712440018e20, 3.986004418e14


@pytest.mark.parametrize('q', [1e-12, 3e-6, 0.2, 2.5, -0.4])
def test_battin_f_is_three_halves_power_minus_one(q):
    """f(q) = (1 + q)^{3/2} − 1, computed here in extended precision."""
    want = float((np.longdouble(1) + np.longdouble(q)) ** np.longdouble(1.5) - 1)
    assert float(battin_f(np.array([q]))[0]) == pytest.approx(want, rel=1e-14)


def test_differential_gravity_is_the_naive_difference_in_extended_precision():
    """δa_j = GM_j [(r_j − r_s)/|r_j − r_s|³ − (r_j − r_t)/|r_j − r_t|³], d_j = r_t − r_j, r_s =
    r_t + ρ; 80-bit long double makes the naive difference accurate to ~1e-9 relative."""
    d = np.array([[1.48e11, 2.1e9, -3.3e8], [1.2e9, -4.0e8, 7.7e7]])
    gm = np.array([GM_SUN, GM_EARTH])
    rho = np.array([0.4, -0.3, 3.88e7])
    got = differential_gravity(d, rho, gm)
    for j in range(2):
        dj, r = d[j].astype(np.longdouble), rho.astype(np.longdouble)
        body_to_s, body_to_t = dj + r, dj
        naive = -np.longdouble(gm[j]) * (body_to_s / np.sum(body_to_s ** 2) ** 1.5 - body_to_t / np.sum(body_to_t ** 2) ** 1.5)
        assert np.allclose(got[j], np.asarray(naive, dtype=float), rtol=1e-8, atol=0.0)


@pytest.mark.parametrize('rho', [(0.5, -0.3, 3.88e7), (3.0e7, -2.0e7, 1.5e7)])
def test_grid_row_acceleration_is_gravity_plus_plate_minus_telescope_srp(rho):
    """RelativeAccel on a packed row equals Σ differential_gravity + the flat-plate acceleration
    of the starshade (Sun direction −(d_sun + ρ)) − the telescope SRP stored in the row: on the
    LOS and for a separation far off it along every axis (the formula holds for any ρ)."""
    d = np.array([[1.2e9, -4.0e8, 7.7e7], [1.48e11, 2.1e9, -3.3e8], [3.0e8, 1.0e8, -2.0e7]])
    gm = np.array([GM_EARTH, GM_SUN, 4.9e12])
    tel = np.array([1e-7, -2e-7, 3e-8])
    normal = np.array([0.1, -0.2, -1.0]) / math.sqrt(1.05)
    row = pack_rows(d[None], gm, tel[None], normal[None])[0]
    specular, diffuse = 0.04, 0.04
    accel = RelativeAccel(3, 1, specular, diffuse)
    rho = np.array(rho)
    area_over_mass, p1au = 350.0 / 1300.0, 4.56e-6
    got = accel(row.tolist(), *rho, p1au * AU_M ** 2 * area_over_mass)
    plate = flat_plate_force(-(d[1] + rho), normal, area_over_mass, specular, diffuse, p1au)
    want = differential_gravity(d, rho, gm).sum(axis=0) + plate - tel
    assert np.allclose(got, want, rtol=1e-12, atol=1e-22)


def test_rk4_is_exact_for_a_constant_acceleration():
    """A row with one far, weak body and no SRP gives a nearly uniform field; with the field
    zeroed by a zero GM the step is pure kinematics, and with the telescope SRP alone the relative
    acceleration is the constant −a_tel: x + v + ½a, v + a exactly (RK4 is exact for it)."""
    a_tel = np.array([2e-6, -1e-6, 4e-7])
    row = pack_rows(np.array([[[1e12, 0.0, 0.0]]]), np.array([0.0]), a_tel[None], np.array([[0.0, 0.0, 1.0]]))[0]
    accel = RelativeAccel(1, 0, 0.0, 0.0)
    rows = [row.tolist()] * 3
    state = (0.1, -0.2, 3.88e7, 1e-3, 2e-3, -0.01)
    out = accel.rk4(rows, state, 0.0)
    a = -a_tel
    want = [*(np.array(state[:3]) + np.array(state[3:]) + 0.5 * a), *(np.array(state[3:]) + a)]
    assert np.allclose(out, want, rtol=0.0, atol=1e-12)
    # The same step with the start acceleration given.
    assert np.allclose(accel.rk4(rows, state, 0.0, a1=tuple(a)), want, rtol=0.0, atol=1e-12)


def test_rk4_matches_the_exact_solution_of_a_linear_field_to_fifth_order():
    """Near a body the field is ~linear in ρ; one 1 s RK4 step of ẍ = −k x from a body-free
    direction agrees with cos/sin to O(k³) (k = GM/d³ ≈ 2e-7 s⁻² here, so to ~1e-19 relative)."""
    d = np.array([[0.0, 0.0, 1.0e7]])
    gm = np.array([GM_EARTH])
    row = pack_rows(d[None], gm, np.zeros((1, 3)), np.array([[0.0, 0.0, 1.0]]))[0]
    accel = RelativeAccel(1, 0, 0.0, 0.0)
    state = (1000.0, 0.0, 0.0, 0.0, 0.5, 0.0)
    out = np.array(accel.rk4([row.tolist()] * 3, state, 0.0))
    w = math.sqrt(GM_EARTH / 1.0e7 ** 3)
    # x: the lateral tidal term is −GM/d³·x (the body lies along z at 1e7 m)
    assert out[0] == pytest.approx(1000.0 * math.cos(w), rel=1e-12)
    assert out[3] == pytest.approx(-1000.0 * w * math.sin(w), rel=1e-6)
    assert out[1] == pytest.approx(0.5 * math.sin(w) / w, rel=1e-12)


def test_cannonball_srp_points_away_from_the_sun_with_inverse_square():
    s = np.array([[AU_M, 0.0, 0.0], [0.0, -2.0 * AU_M, 0.0]])
    a = cannonball_acceleration(s, 0.02, 1.3, 4.56e-6)
    assert np.allclose(a[0], [-1.3 * 0.02 * 4.56e-6, 0.0, 0.0], rtol=1e-14, atol=0.0)
    assert np.allclose(a[1], [0.0, 1.3 * 0.02 * 4.56e-6 / 4.0, 0.0], rtol=1e-14, atol=0.0)


def quiet_model(**overrides) -> ThrusterModel:
    return ThrusterModel(default_config(**{'thrusters.magnitude_variation_3sigma': 0.0,
                                           'thrusters.angle_variation_3sigma_deg': 0.0,
                                           'thrusters.delay_3sigma_s': 0.0, **overrides}))


def test_command_checks_name_each_bound():
    model = quiet_model()
    ok = np.full(N_THRUSTERS, 0.01)
    assert model.check(ok) is None
    assert model.check(np.zeros(N_THRUSTERS)) is None
    assert model.check(np.full(N_THRUSTERS, 0.95)) is None
    assert model.check(np.zeros(15)) == 'expected 16 on-times, got shape (15,)'
    bad = ok.copy()
    bad[3] = np.nan
    assert model.check(bad) == 'non-finite on-time'
    bad[3] = -1e-9
    assert model.check(bad) == 'negative on-time'
    bad[3] = 0.9501
    assert model.check(bad) == 'on-time above the maximum 0.95 s'
    # a missing on-time (None) reads as NaN: refused, not taken for an idle (all-zero) command
    assert model.check([None] * N_THRUSTERS) == 'non-finite on-time'


def test_schedule_draws_delay_magnitudes_and_tilts_in_order():
    """The per-burn errors are, in this order, one normal for the delay, 16 for the magnitudes and
    32 for the tilts (rebuilt from a generator with the same seed); commands below the true
    minimum on-time do not fire and use no propellant."""
    cfg = default_config(**{'thrusters.delay_3sigma_s': 0.15, 'thrusters.magnitude_variation_3sigma': 0.03,
                            'thrusters.angle_variation_3sigma_deg': 0.3})
    model = ThrusterModel(cfg)
    on = np.zeros(N_THRUSTERS)
    on[[0, 5, 9]] = [0.2, 0.004, 0.3]
    burn = model.schedule(100.0, on, np.random.default_rng(8))
    twin = np.random.default_rng(8)
    delay = cfg.delay_s + cfg.delay_sigma_s * twin.standard_normal()
    magnitude = 1.0 + cfg.magnitude_variation_sigma * twin.standard_normal(N_THRUSTERS)
    assert burn.command_s == 100.0
    assert burn.start_s == pytest.approx(100.0 + delay, abs=1e-12)
    assert np.allclose(burn.forces, np.array(cfg.true_force_n) * magnitude, rtol=1e-15, atol=0.0)
    assert burn.on_times.tolist() == [0.2 if i == 0 else 0.3 if i == 9 else 0.0 for i in range(N_THRUSTERS)]
    assert burn.end_s == pytest.approx(burn.start_s + 0.3, abs=1e-12)
    isp_g0 = cfg.layout.isp_s * G0
    assert burn.mass_flow[5] == 0.0 and burn.mass_flow[0] == pytest.approx(burn.forces[0] / isp_g0, rel=1e-15)
    assert burn.total_propellant_kg == pytest.approx((burn.forces[0] * 0.2 + burn.forces[9] * 0.3) / isp_g0, rel=1e-14)
    assert model.schedule(100.0, np.full(N_THRUSTERS, 0.004), np.random.default_rng(8)) is None
    # The tilts are the next 32 normals: each direction turned by exactly |tilt| (an exact rotation).
    tilts = cfg.angle_variation_sigma_rad * twin.standard_normal((N_THRUSTERS, 2))
    turned = np.degrees(np.arccos(np.clip(np.sum(burn.directions * np.array(cfg.true_directions), axis=1), -1, 1)))
    assert np.allclose(turned, np.degrees(np.linalg.norm(tilts, axis=1)), rtol=1e-6, atol=1e-9)
    # The true minimum on-time itself fires.
    at_min = np.zeros(N_THRUSTERS)
    at_min[3] = cfg.min_on_time_s
    assert model.schedule(100.0, at_min, np.random.default_rng(8)).on_times[3] == cfg.min_on_time_s
    # The delay never goes negative: thrust cannot start before the command.
    hasty = ThrusterModel(default_config(**{'thrusters.delay_s': 0.0, 'thrusters.delay_3sigma_s': 0.3}))
    starts = [hasty.schedule(5.0, on, np.random.default_rng(s)).start_s for s in range(20)]
    assert min(starts) == 5.0 and max(starts) > 5.0


def single_thruster_burn(model: ThrusterModel, i: int, start: float, on_time: float) -> Burn:
    on = np.zeros(N_THRUSTERS)
    on[i] = on_time
    burn = model.schedule(start - model.cfg.delay_s, on, np.random.default_rng(0))
    assert burn is not None and burn.start_s == pytest.approx(start, abs=1e-12)
    return burn


def test_integrated_burn_obeys_the_rocket_equation_on_a_still_body():
    """Non-rotating body (R = Rx(π)), one thruster of force F for T seconds from mass m0: Δv =
    Isp g0 ln(m0 / (m0 − ṁT)) along R d, Δr = ∫ (t1 − τ) a(τ) dτ (scipy quad), propellant ṁT; the
    same burn split over two steps adds up to the same totals and books its Δv on the burn."""
    model = quiet_model()
    still = PrescribedAttitude(0.0, 0.0, 0.0)
    R = still.matrices(0.0)
    i, start, T, m0 = 4, 10.3, 0.6, 1000.0
    burn = single_thruster_burn(model, i, start, T)
    F, d = burn.forces[i], burn.directions[i]
    mdot = F / (model.cfg.layout.isp_s * G0)
    t0, t1 = 10.0, 11.0
    dv, dr, used = ThrusterModel.integrate([burn], t0, t1, still, m0)
    assert np.allclose(dv, model.cfg.layout.isp_s * G0 * math.log(m0 / (m0 - mdot * T)) * (R @ d), rtol=1e-12, atol=0.0)
    dr_mag = quad(lambda tau: (t1 - tau) * F / (m0 - mdot * (tau - start)), start, start + T, epsabs=0.0, epsrel=1e-13)[0]
    assert np.allclose(dr, dr_mag * (R @ d), rtol=1e-10, atol=0.0)
    assert used == pytest.approx(mdot * T, rel=1e-14)
    assert np.array_equal(burn.delta_v, dv) and burn.propellant_kg == pytest.approx(used, rel=1e-14)
    split = single_thruster_burn(model, i, start, T)
    dv1, _, used1 = ThrusterModel.integrate([split], t0, 10.5, still, m0)
    dv2, _, used2 = ThrusterModel.integrate([split], 10.5, t1, still, m0 - used1)
    assert np.allclose(dv1 + dv2, dv, rtol=1e-13, atol=0.0)
    assert used1 + used2 == pytest.approx(used, rel=1e-14)
    assert used1 == pytest.approx(mdot * 0.2, rel=1e-14)


def test_two_burns_in_one_step_each_book_their_own_share():
    """Two overlapping single-thruster burns: the step's Δv is the sum of what each books, and the
    mass both drain together lowers each one's acceleration (the combined rocket equation)."""
    model = quiet_model()
    still = PrescribedAttitude(0.0, 0.0, 0.0)
    a, b = single_thruster_burn(model, 0, 10.1, 0.5), single_thruster_burn(model, 8, 10.3, 0.5)
    m0 = 900.0
    dv, _, used = ThrusterModel.integrate([a, b], 10.0, 11.0, still, m0)
    assert np.allclose(dv, a.delta_v + b.delta_v, rtol=1e-14, atol=1e-18)
    assert used == pytest.approx(a.propellant_kg + b.propellant_kg, rel=1e-14)
    ma, mb = a.mass_flow[0], b.mass_flow[8]
    assert used == pytest.approx(0.5 * (ma + mb), rel=1e-14)

    def mass(tau):
        return m0 - ma * (min(tau, 10.6) - 10.1) - mb * max(0.0, min(tau, 10.8) - 10.3)
    want_b = quad(lambda tau: b.forces[8] / mass(tau), 10.3, 10.8, points=[10.6], epsabs=0.0, epsrel=1e-13)[0]
    assert np.linalg.norm(b.delta_v) == pytest.approx(want_b, rel=1e-10)
    # Δr over the step is the sum over its parts: over [10, 10.5] and [10.5, 11] (each cut into
    # several intervals by the starts and ends), Δr = Δr₁ + Δv₁·0.5 s + Δr₂.
    a2, b2 = single_thruster_burn(model, 0, 10.1, 0.5), single_thruster_burn(model, 8, 10.3, 0.5)
    _, dr, _ = ThrusterModel.integrate([a, b], 10.0, 11.0, still, m0)
    dv1, dr1, used1 = ThrusterModel.integrate([a2, b2], 10.0, 10.5, still, m0)
    _, dr2, _ = ThrusterModel.integrate([a2, b2], 10.5, 11.0, still, m0 - used1)
    assert np.allclose(dr, dr1 + 0.5 * dv1 + dr2, rtol=1e-12, atol=0.0)


def test_a_spinning_body_turns_the_impulse():
    """Spin only (about body z, which is −z of F here): a thruster's impulse is F∫R(τ)d dτ / m,
    against a 2000-point midpoint rule of the closed-form attitude."""
    model = quiet_model()
    spin = PrescribedAttitude(math.radians(6.0), 0.0, 0.0, spin_phase_rad=0.4)
    burn = single_thruster_burn(model, 2, 10.2, 0.7)
    m0 = 1e9                                    # mass change negligible: pure rotation
    dv, _, _ = ThrusterModel.integrate([burn], 10.0, 11.0, spin, m0)
    tau = 10.2 + (np.arange(2000) + 0.5) / 2000 * 0.7
    want = burn.forces[2] * (spin.matrices(tau) @ burn.directions[2]).mean(axis=0) * 0.7 / m0
    assert np.allclose(dv, want, rtol=1e-6, atol=0.0)


def test_rk4_step_matches_a_tight_integration_of_the_same_field():
    """Strong, curved field (the Earth at 1000 km: GM/d³ = 4e-4 s⁻², its tidal term over 1 km
    ~0.4 m/s²) with a velocity along every axis: one RK4 step against DOP853 at rtol 1e-13 on the
    same acceleration function. RK4's own error here is ~(GM/d³)^{5/2}·|ρ|/120 ≈ 3e-8 m; a wrong
    stage (e.g. x − ½v instead of x + ½v) errs by ~GM/d³·|v|/6 ≈ 7e-5 m."""
    from scipy.integrate import solve_ivp
    d = np.array([[0.0, 0.0, 1.0e6]])
    row = pack_rows(d[None], np.array([GM_EARTH]), np.zeros((1, 3)), np.array([[0.0, 0.0, 1.0]]))[0].tolist()
    accel = RelativeAccel(1, 0, 0.0, 0.0)
    state = (800.0, -600.0, 300.0, 1.0, -0.7, 0.4)

    def rhs(_, s):
        return [*s[3:], *accel(row, s[0], s[1], s[2], 0.0)]
    ref = solve_ivp(rhs, (0.0, 1.0), state, method='DOP853', rtol=1e-13, atol=1e-12).y[:, -1]
    out = np.array(accel.rk4([row] * 3, state, 0.0))
    assert np.allclose(out[:3], ref[:3], rtol=0.0, atol=1e-6)
    assert np.allclose(out[3:], ref[3:], rtol=0.0, atol=1e-6)


def test_quaternion_has_a_non_negative_scalar_part_and_the_matrix_rotation():
    """quaternion(t) is the rotation of matrices(t) (scipy's conversion, a second method), with
    the sign chosen so that w ≥ 0."""
    from scipy.spatial.transform import Rotation
    att = PrescribedAttitude(math.radians(2.0), math.radians(1.0), math.radians(4.0), 0.3, -1.1)
    for t in np.linspace(0.0, 200.0, 41):
        q = att.quaternion(float(t))
        want = Rotation.from_matrix(att.matrices(float(t))).as_quat()
        want = want if want[3] >= 0.0 else -want
        assert q[3] >= 0.0
        assert np.allclose(q, want, rtol=0.0, atol=1e-12), t


def test_attitude_phases_default_to_zero():
    """Without phases the body starts at R = Rx(π)·Ry(β) (ψ = φ = 0 in R = Rx(π)·Rz(ψ)·Ry(β)·Rz(φ)):
    the spin axis at (sin β, 0, −cos β), the body x axis at (cos β, 0, sin β)."""
    beta = math.radians(1.0)
    r = PrescribedAttitude(math.radians(2.0), beta, math.radians(4.0)).matrices(0.0)
    want = np.diag([1.0, -1.0, -1.0]) @ np.array([[math.cos(beta), 0.0, math.sin(beta)], [0.0, 1.0, 0.0],
                                                   [-math.sin(beta), 0.0, math.cos(beta)]])
    assert np.allclose(r, want, rtol=0.0, atol=1e-15)

