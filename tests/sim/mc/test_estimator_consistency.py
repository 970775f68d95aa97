"""Estimator consistency in closed-loop runs of the default scenario (the seeds' system), against
the truth model's own errors rather than the filter's assumptions: per-run tag bias and clock
drift, the 1 s systematic delay the flight software does not know, jitter, thruster execution
errors and delay variation, the mass error, finite burns on the spinning body, the real slowly
varying differential acceleration. Bounds are χ² / binomial quantiles at a 1 % family-wise level
(`starshade_sim.mc.consistency`): a consistent filter fails one of these tests with probability
≤ 1 %. See docs/estimator_consistency.md for the measured tables."""
import pytest

from starshade_sim.mc.consistency import BLOCKS, closed_loop
from starshade_sim.run.scenario import load_scenario

SEEDS = range(700, 712)
DURATION_S = 2401.0
CHECKPOINTS_S = (600.0, 1200.0, 1800.0, 2400.0)


@pytest.fixture(scope='module')
def seeds_system():
    return closed_loop(load_scenario(), SEEDS, DURATION_S, CHECKPOINTS_S)


@pytest.fixture(scope='module')
def sigma_at_truth():
    scenario = load_scenario().with_params('shear_sensor', **{'conservative.sigma_reported_at': 'truth'})
    return closed_loop(scenario, SEEDS, DURATION_S, CHECKPOINTS_S)


@pytest.mark.slow
def test_position_velocity_and_range_are_consistent_in_the_seeds_system(seeds_system):
    """Lateral position and velocity NEES at every checkpoint, and the range NIS (mean and the
    fraction above the χ²(1) 99 % quantile over ~28,000 samples), within their bounds."""
    for block in ('lateral_position', 'lateral_velocity'):
        r = seeds_system['nees'][block]
        assert all(r['inside']), (block, r)
    r = seeds_system['nis']['/sensors/range']
    assert r['samples'] > 25_000 and r['mean_inside'] and r['fraction_inside'], r


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason='the shear σ read off the curve at the measured offset gives '
                   'noise-dependent weights that bias the lateral acceleration estimate (~1.4σ in x); '
                   'docs/estimator_consistency.md')
def test_acceleration_errors_are_consistent_in_the_seeds_system(seeds_system):
    assert all(seeds_system['nees']['lateral_acceleration']['inside'])


@pytest.mark.slow
def test_every_block_is_consistent_when_the_sensor_reports_its_true_sigma(sigma_at_truth):
    """The same runs (same seeds, same draws) with the shear σ read off the curve at the true offset:
    the filter then covers every other error of the truth model, in every block and both NIS."""
    assert set(sigma_at_truth['nees']) == set(BLOCKS)
    for block, r in sigma_at_truth['nees'].items():
        assert all(r['inside']), (block, r)
    for topic, r in sigma_at_truth['nis'].items():
        assert r['mean_inside'] and r['fraction_inside'], (topic, r)
