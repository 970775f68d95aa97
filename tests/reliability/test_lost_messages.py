"""Lost sensor messages (`fault.drop_fraction` of the sensor nodes): the estimator waits its input
timeout, estimates without the sample (a 'no … message this tick' diagnostic), and the run meets
the requirement."""
import pytest
from reliability_helpers import Bag, all_finite, run, summary

pytestmark = pytest.mark.slow

DURATION, DROP = 200, 0.2


def _drop_body(out):
    # input_timeout_s 0.3 (default 1 s) keeps the test short: each dropped sample costs one wait;
    # a lockstep timeout of 30 s (default 5 s) only fires on a real hang, not on a loaded machine
    code, _, err = run(out, DURATION, '--set', f'shear_sensor.fault.drop_fraction={DROP}',
                       '--set', f'range_sensor.fault.drop_fraction={DROP}', '--set', 'estimator.input_timeout_s=0.3',
                       '--set', 'starshade_env.lockstep.timeout_s=30')
    return code, err, out, Bag(out / 'bag')


BACKGROUND_RUNS = {'drops': _drop_body}


@pytest.fixture(scope='module')
def drop_run(background):
    return background.result('drops', _drop_body)


@pytest.mark.parametrize('topic', ['/sensors/shear', '/sensors/range'])
def test_every_drop_is_reported_and_coasted(drop_run, topic):
    code, err, out, bag = drop_run
    assert code == 0, err[-3000:]
    dropped = DURATION - bag.counts[topic]
    # binomial(200, 0.2): 40 ± 6; far outside this the option does not work
    assert 15 <= dropped <= 65, dropped
    reported = bag.messages('estimator', f'no {topic} message this tick')
    assert all(d[3]['reason'] == 'input timeout' for d in reported)
    # Every dropped sample is reported. A real sample later than the 0.3 s wait is reported too (and
    # then used a tick late): how many depends on the machine's load (measured 0–1 at 0.3 s on a
    # loaded machine, 11 at 0.1 s and load 15), so it is printed, not asserted.
    assert dropped <= len(reported), (dropped, len(reported))
    print(f'{topic}: {dropped} dropped, {len(reported)} reported ({len(reported) - dropped} late)')


def test_filter_coasts_and_the_run_meets_the_requirement(drop_run):
    code, err, out, bag = drop_run
    s = summary(out)
    assert s['completed'] and s['requirement_met'] and s['ticks'] == DURATION
    assert not [d for d in bag.diags if d[2].startswith('lockstep timeout')]
    assert len(bag.estimates) == DURATION and all_finite(e for _, e in bag.estimates)
    assert all_finite(v for _, v in bag.delta_v) and all_finite(bag.thruster)
    errors = [e for t, e in bag.estimate_errors() if t >= 20e9]
    assert max(errors) < 0.1, max(errors)
    late = sum(bag.rejected('estimator', t)['older than filter time'] for t in ('/sensors/shear', '/sensors/range'))
    print(f'max lateral estimate error {max(errors):.3f} m; late samples rejected as older than filter time: {late}')
