"""Timing model of the shear and range sensors (starshade_sensing.timing): tags versus true sample
instants show the configured bias, clock drift, jitter and delay; the measured state is the truth
at the true sample instant. Tolerances come from the sample statistics of the draws."""
import numpy as np
import pytest

from starshade_msgs_py.params import ParameterError, validate
from starshade_msgs_py.types import NS_PER_S, RelativeAcceleration, RelativeState
from starshade_sensing.config import RANGE_PARAMS, RangeConfig, TimingConfig
from starshade_sensing.range import RangeSensor
from starshade_sensing.timing import SampleTimer, TruthHistory


def timing(**kw) -> TimingConfig:
    return TimingConfig.from_params(validate(RANGE_PARAMS, kw))


def run_timer(cfg: TimingConfig, n_ticks: int, seed: int = 0):
    timer = SampleTimer(cfg, np.random.default_rng(seed))
    delivered = []          # (tick s, sample)
    for k in range(n_ticks):
        s = timer.poll(float(k))
        if s is not None:
            delivered.append((float(k), s))
    return timer, delivered


def test_tags_show_bias_jitter_drift_and_delay():
    """The tag is the true sample instant + the 1 s systematic delay + the per-run bias − the
    jitter: the flight software, which does not know the delay, sees every sample 1 s young."""
    period_err, bias, jitter3, delay = 0.004, -0.08, 0.003, 1.0
    cfg = timing(**{'dispersion.clock_period_error_s': period_err, 'dispersion.time_tag_bias_s': bias,
                    'sample_time_noise_3sigma_s': jitter3})
    assert cfg.systematic_delay_s == delay
    timer, out = run_timer(cfg, 5000)
    ticks = np.array([k for k, _ in out])
    true_t = np.array([s.true_time_s for _, s in out])
    tags = np.array([s.tag_ns for _, s in out]) / NS_PER_S
    idx = np.array([s.index for _, s in out])
    err = tags - true_t                                  # = delay + bias − ε_n
    n = err.size
    sigma = jitter3 / 3
    assert abs(err.mean() - (delay + bias)) < 5 * sigma / np.sqrt(n)
    assert abs(err.std() / sigma - 1.0) < 5 / np.sqrt(2 * n)
    # drift: the tags advance by the true (wrong) period, exactly (tags are the schedule + bias)
    slope = np.polyfit(idx, tags, 1)[0]
    assert slope == pytest.approx(1.0 + period_err, abs=1e-9)
    # delay: delivered at the first tick at or after true time + 1 s, so tagged within the tick
    # before the delivering one, shifted by the bias
    lag = ticks - true_t
    assert np.all(lag >= 1.0 - 1e-9) and np.all(lag < 2.0)
    ahead = tags - ticks
    assert np.all(ahead <= bias + 5 * sigma) and np.all(ahead > -1.0 + bias - 5 * sigma)
    # a slow clock (period > tick) makes ticks without a new sample, ~ one per 1/period_err ticks
    n_none = 5000 - n
    assert abs(n_none - 5000 * period_err / (1 + period_err)) <= 3
    assert timer.dropped_samples == 0


def test_fast_clock_drops_superseded_samples():
    cfg = timing(**{'dispersion.clock_period_error_s': -0.01})
    timer, out = run_timer(cfg, 3000)
    # every tick delivers one once the first sample is old enough (tick 1 or 2, by its jitter)
    assert len(out) >= 3000 - 2 and out[-1][0] == 2999.0
    idx = np.array([s.index for _, s in out])
    assert np.all(np.diff(idx) >= 1)
    skipped = int(idx[-1] + 1 - idx.size)              # sample indices never delivered
    assert timer.dropped_samples == skipped
    assert abs(skipped - 3000 * 0.01 / 0.99) <= 3


def test_half_hz_variant_and_deterministic_for_a_seed():
    cfg = timing(sample_period_s=2.0)
    _, a = run_timer(cfg, 200, seed=7)
    _, b = run_timer(cfg, 200, seed=7)
    assert [s for _, s in a] == [s for _, s in b]
    assert 98 <= len(a) <= 100
    assert np.allclose(np.diff([s.tag_ns for _, s in a]), 2 * NS_PER_S)


def test_negative_tags_are_never_produced():
    cfg = timing(**{'dispersion.time_tag_bias_s': -1.6})
    _, out = run_timer(cfg, 10)
    assert all(s.tag_ns >= 0 for _, s in out) and out[0][1].index == 1


def test_clock_error_cannot_make_the_period_vanish():
    with pytest.raises(ParameterError):
        timing(sample_period_s=0.1, sample_phase_s=0.05, **{'dispersion.clock_period_error_s': -0.08})
    with pytest.raises(ParameterError):
        timing(sample_period_s=0.5)                      # phase 0.5 s is not below the period


def test_nominal_clock_delivers_every_tick_despite_jitter():
    """Mid-tick phase: the jitter never moves a sample across a tick, none is dropped."""
    timer, out = run_timer(timing(), 3000)
    assert timer.dropped_samples == 0 and len(out) == 3000 - 2
    ages = np.array([k - s.true_time_s for k, s in out])
    assert np.all(np.abs(ages - 1.5) < 0.02)


def test_hermite_interpolation_exact_for_cubic_motion():
    hist = TruthHistory(span_s=10.0)
    c = np.array([0.3, -0.2, 1e3]), np.array([1e-3, 2e-3, 0.2]), np.array([1e-6, -2e-6, 3e-6]), 1e-7

    def pos(t):
        return c[0] + c[1] * t + c[2] * t ** 2 + c[3] * t ** 3

    def vel(t):
        return c[1] + 2 * c[2] * t + 3 * c[3] * t ** 2
    for k in range(6):
        hist.add(RelativeState(k * NS_PER_S, pos(k), vel(k)),
                 RelativeAcceleration(k * NS_PER_S, 2 * c[2] + 6 * c[3] * k))
    for t in (0.5, 2.3, 4.999):
        assert np.allclose(hist.position_at(t), pos(t), rtol=0, atol=1e-9)
    # outside the stored ticks: propagated with velocity and acceleration (cubic term missing)
    assert np.allclose(hist.position_at(-0.01), pos(-0.01), atol=1e-9)


def test_range_is_truth_at_the_true_sample_instant():
    """With a zero-noise range sensor the measured z reveals the sample instant: z(τ − D − b)
    differs from it by v_z·ε, so (range − z(τ − b))/v_z reproduces the jitter statistics."""
    vz, bias, jitter3 = 3.0, 0.05, 0.003
    params = validate(RANGE_PARAMS, {'sigma_3_m': 0.0, 'sample_time_noise_3sigma_s': jitter3,
                                     'dispersion.time_tag_bias_s': bias,
                                     'dispersion.clock_period_error_s': 0.002})
    sensor = RangeSensor(RangeConfig.from_params(params), np.random.default_rng(3))
    z0 = 38.8e6
    eps = []
    for k in range(3000):
        rel = RelativeState(k * NS_PER_S, np.array([0.1, 0.2, z0 + vz * k]), np.array([0.0, 0.0, vz]))
        m = sensor.observe(rel, RelativeAcceleration(k * NS_PER_S, np.zeros(3)))
        if m is not None:
            assert m.variance == 0.0
            eps.append((m.range_m - (z0 + vz * (m.stamp_ns / NS_PER_S - 1.0 - bias))) / vz)
    eps = np.array(eps)
    sigma = jitter3 / 3
    assert abs(eps.mean()) < 5 * sigma / np.sqrt(eps.size) + 1e-9
    assert abs(eps.std() / sigma - 1.0) < 5 / np.sqrt(2 * eps.size)


def test_timing_draws_do_not_depend_on_the_error_model():
    """Common random numbers: the jitter and the measurement error come from separate child
    streams, so a shear model that draws many numbers per sample (like the image chain) leaves
    every tag and true sample instant as they are with the conservative model."""
    from starshade_sensing.config import SHEAR_PARAMS, ShearConfig
    from starshade_sensing.shear import ShearSensor

    class Greedy:
        def measure(self, true_xy, rng):
            rng.standard_normal(1000)
            return true_xy, np.eye(2)

    def tags(model):
        cfg = ShearConfig.from_params(validate(SHEAR_PARAMS, {'dispersion.clock_period_error_s': 0.003}))
        sensor = ShearSensor(cfg, np.random.default_rng(12))
        if model is not None:
            sensor.model = model
        out = []
        for k in range(300):
            m = sensor.observe(RelativeState(k * NS_PER_S, np.array([0.1, 0.0, 38.8e6]), np.zeros(3)),
                               RelativeAcceleration(k * NS_PER_S, np.zeros(3)))
            out.append(None if m is None else m.stamp_ns)
        return out, sensor._timer._pending.true_time_s

    assert tags(None) == tags(Greedy())
