"""Per-run dispersions: reproducible from the seed alone, independent per factor, and distributed
with the seeds' 3σ values."""
import numpy as np

from starshade_sim.run.dispersions import FACTORS, draw
from starshade_sim.run.scenario import load_scenario


def _disp(**changes):
    d = load_scenario().dispersions()
    d.update(changes)
    return d


def test_same_seed_same_draw_other_seed_other_draw():
    a, b, c = draw(_disp(), 11), draw(_disp(), 11), draw(_disp(), 12)
    assert a.node_params == b.node_params
    np.testing.assert_array_equal(a.estimate_error, b.estimate_error)
    assert a.node_params != c.node_params


def test_zeroing_one_factor_leaves_the_others_unchanged():
    base = draw(_disp(), 5)
    zeroed = draw(_disp(**{k: 0.0 for k in FACTORS['mass_knowledge']}), 5)
    env0, env1 = base.node_params['starshade_env'], zeroed.node_params['starshade_env']
    assert env1['dispersion.propellant_mass_error_kg'] == 0.0 != env0['dispersion.propellant_mass_error_kg']
    for key in env0:
        if key != 'dispersion.propellant_mass_error_kg':
            assert env0[key] == env1[key], key
    np.testing.assert_array_equal(base.estimate_error, zeroed.estimate_error)


def test_disabled_means_nominal():
    d = draw(_disp(enabled=False), 3)
    env = d.node_params['starshade_env']
    assert env['dispersion.propellant_mass_error_kg'] == 0.0
    assert not np.any(env['dispersion.thrust_magnitude_bias_unknown'])
    assert not np.any(d.estimate_error)
    assert env['dispersion.spin_phase_deg'] == 0.0 == env['dispersion.precession_phase_deg']


def test_sample_statistics_match_the_seeds_three_sigma():
    n = 2000
    disp = _disp()
    draws = [draw(disp, s) for s in range(n)]
    mass = np.array([d.node_params['starshade_env']['dispersion.propellant_mass_error_kg'] for d in draws])
    lat = np.array([d.node_params['starshade_env']['dispersion.initial_position_offset_m'][0] for d in draws])
    lon = np.array([d.node_params['starshade_env']['dispersion.initial_position_offset_m'][2] for d in draws])
    tag = np.array([d.node_params['shear_sensor']['dispersion.time_tag_bias_s'] for d in draws])
    ang = np.array([d.node_params['starshade_env']['dispersion.thrust_angle_bias_unknown_rad'] for d in draws])
    tilt = np.hypot(ang[:, 0::2], ang[:, 1::2]).ravel()
    tol = 4 / np.sqrt(2 * n)        # relative standard error of a sample σ, ×4
    for sample, three_sigma in ((mass, 50.0), (lat, 0.7), (lon, 150e3), (tag, 0.1)):
        assert abs(np.std(sample) / (three_sigma / 3) - 1) < tol
        assert abs(np.mean(sample)) < 4 * three_sigma / 3 / np.sqrt(n)
    # RMS tilt angle = 3σ/3
    assert abs(np.sqrt(np.mean(tilt ** 2)) / np.radians(0.75 / 3) - 1) < tol
    # the known and unknown biases of one run are independent draws
    known = np.array([d.node_params['starshade_env']['dispersion.thrust_magnitude_bias_known'][0] for d in draws])
    unknown = np.array([d.node_params['starshade_env']['dispersion.thrust_magnitude_bias_unknown'][0] for d in draws])
    assert abs(np.corrcoef(known, unknown)[0, 1]) < 4 / np.sqrt(n)
    # the allocator knows exactly the known biases the environment applies
    for d in draws[:5]:
        assert (d.node_params['thrust_allocator']['dispersion.thrust_magnitude_bias_known']
                == d.node_params['starshade_env']['dispersion.thrust_magnitude_bias_known'])


def test_switching_a_dispersion_off_shifts_no_other_draw():
    """Common random numbers: every drawn quantity has its own stream, so switching the attitude
    phases off (one draw fewer) leaves every other value of the run exactly as it was."""
    on, off = draw(_disp(), 8), draw(_disp(attitude_phases_uniform=False), 8)
    env_on, env_off = on.node_params['starshade_env'], off.node_params['starshade_env']
    assert env_off['dispersion.spin_phase_deg'] == 0.0 == env_off['dispersion.precession_phase_deg']
    assert env_on['dispersion.spin_phase_deg'] != 0.0
    phases = ('dispersion.spin_phase_deg', 'dispersion.precession_phase_deg')
    assert {k: v for k, v in env_on.items() if k not in phases} == {k: v for k, v in env_off.items() if k not in phases}
    assert {n: p for n, p in on.node_params.items() if n != 'starshade_env'} == \
        {n: p for n, p in off.node_params.items() if n != 'starshade_env'}
    np.testing.assert_array_equal(on.estimate_error, off.estimate_error)


def test_attitude_phases_are_uniform_and_independent():
    """Kolmogorov–Smirnov against U(0°, 360°) for both phases over 2000 runs (p > 0.001), and no
    correlation between them beyond 4/√n."""
    from scipy import stats
    n = 2000
    draws = [draw(_disp(), s).node_params['starshade_env'] for s in range(n)]
    spin = np.array([d['dispersion.spin_phase_deg'] for d in draws])
    prec = np.array([d['dispersion.precession_phase_deg'] for d in draws])
    for phase in (spin, prec):
        assert np.all((phase >= 0.0) & (phase < 360.0))
        assert stats.kstest(phase, stats.uniform(0.0, 360.0).cdf).pvalue > 1e-3
    assert abs(np.corrcoef(spin, prec)[0, 1]) < 4 / np.sqrt(n)
