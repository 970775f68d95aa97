"""Parameters of the sensing cores (shear, range, attitude) and their frozen config dataclasses.

Values come from the seeds' parameter table (docs/design.md sections 3 and 5). The per-run timing
dispersions (`dispersion.*`) are drawn by `starshade_sim.run.dispersions` from the scenario's 3σ values
(average sample time uncertainty 10 ms 3σ, time-tagging uncertainty 100 ms 3σ) and handed in as
parameters; the cores never draw them. Per-sample noise comes from the core's `rng`.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from starshade_msgs_py.params import ParameterError, ParamSpec, mark_live

ARCSEC_TO_RAD = math.pi / (180.0 * 3600.0)
DEG_TO_RAD = math.pi / 180.0

#: Environment variable that overrides the default LOWFS library cache directory.
CACHE_ENV_VAR = 'STARSHADE_CACHE_DIR'
DEFAULT_CACHE_DIR = Path('~/.cache/starshade/lowfs')

# Timing parameters shared by the shear and range sensors (same names in both nodes).
_TIMING_PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec('sample_period_s', 1.0,
              'nominal sample period of the sensor, s (1 Hz; the 0.5 Hz robustness variant uses 2.0)',
              minimum=0.1, maximum=60.0),
    ParamSpec('sample_time_noise_3sigma_s', 0.003,
              'per-sample jitter of the true sample instant around the sensor schedule, 3σ, s',
              minimum=0.0, maximum=0.5),
    ParamSpec('sample_phase_s', 0.5,
              'first sample instant after the first tick, s: the phase of the sensor schedule '
              'against the 1 s ticks (0.5 = mid-way, where the jitter never straddles a tick)',
              minimum=0.0, maximum=60.0),
    ParamSpec('systematic_delay_s', 1.0,
              'delay from the true sample instant to delivery to the flight software, s',
              minimum=0.0, maximum=30.0),
    ParamSpec('dispersion.clock_period_error_s', 0.0,
              'per-run error of the sensor clock: true mean sample period = sample_period_s + this, s',
              minimum=-0.5, maximum=0.5),
    ParamSpec('dispersion.time_tag_bias_s', 0.0,
              'per-run bias of the time tag relative to the true (jitter-free) sample schedule, s',
              minimum=-5.0, maximum=5.0),
)

SHEAR_PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec('sensor_model', 'conservative',
              "lateral sensor model: 'conservative' (Gaussian, position-dependent σ from the "
              "shipped blue-band curve) or 'image' (LOWFS image matching)",
              choices=('conservative', 'image')),
    *_TIMING_PARAMS,
    ParamSpec('conservative.best_sigma_3_m', 0.30,
              'conservative model: the curve is scaled so that its best (smallest) 3σ error is this, m',
              minimum=1e-4, maximum=10.0),
    ParamSpec('conservative.sigma_reported_at', 'measured',
              "conservative model: where the reported σ is read off the curve: 'measured' offset (what "
              "the flight software can know, the default) or 'truth', the true offset (a truth-model diagnostic: "
              "the noise-dependent weights of 'measured' bias the filter's acceleration estimate, see "
              "docs/estimator_consistency.md)", choices=('measured', 'truth')),
    ParamSpec('image.band', 'blue', 'LOWFS image model: starshade science band (sets geometry)',
              choices=('blue', 'green', 'red')),
    ParamSpec('image.star_magnitude', 8.0,
              'LOWFS image model: target star magnitude (photon budget from the documented zero point)',
              minimum=-2.0, maximum=25.0),
    ParamSpec('image.spot_snr', 0.0,
              'LOWFS image model: if > 0, scale photons so the spot peak has this SNR per pixel '
              'instead of using the star magnitude',
              minimum=0.0, maximum=1e4),
    ParamSpec('image.exposure_s', 1.0, 'LOWFS image model: exposure time per image, s',
              minimum=1e-3, maximum=100.0),
    ParamSpec('image.library_extent_m', 1.5,
              'LOWFS image model: library grid covers ±this in x and y, m', minimum=0.1, maximum=3.0),
    ParamSpec('image.library_step_m', 0.02, 'LOWFS image model: library grid step, m',
              minimum=0.005, maximum=0.2),
    ParamSpec('image.reject_sigma_3_m', 1.0,
              'LOWFS image model: no measurement is reported when the sensor\'s own 3σ error '
              'estimate exceeds this, m', minimum=0.01, maximum=100.0),
    ParamSpec('image.cache_dir', '',
              f'LOWFS image model: library cache directory; empty = ${CACHE_ENV_VAR} or '
              f'{DEFAULT_CACHE_DIR}'),
)

RANGE_PARAMS: tuple[ParamSpec, ...] = (
    *_TIMING_PARAMS,
    ParamSpec('sigma_3_m', 500.0, 'S-band range error, 3σ, m', minimum=0.0, maximum=1e6),
)

ATTITUDE_PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec('attitude_sigma_3_arcsec', 20.0,
              'attitude measurement error per axis (small-angle rotation), 3σ, arcsec',
              minimum=0.0, maximum=3600.0),
    ParamSpec('rate_sigma_3_deg_s', 0.01, 'body-rate measurement error per axis, 3σ, deg/s',
              minimum=0.0, maximum=10.0),
)


@dataclass(frozen=True)
class TimingConfig:
    """Sample timing of one sensor (see `starshade_sensing.timing`). All in seconds."""
    sample_period_s: float
    sample_phase_s: float
    sample_time_noise_sigma_s: float    # 1σ
    systematic_delay_s: float
    clock_period_error_s: float
    time_tag_bias_s: float

    @classmethod
    def from_params(cls, p: dict[str, Any]) -> TimingConfig:
        """Build from a dict returned by `validate(PARAMS, raw)`; cross-field checks raise ParameterError naming the key."""
        if p['sample_period_s'] + p['dispersion.clock_period_error_s'] <= 0.05:
            raise ParameterError('dispersion.clock_period_error_s',
                                 'true sample period sample_period_s + this must exceed 0.05 s')
        if p['sample_phase_s'] >= p['sample_period_s']:
            raise ParameterError('sample_phase_s', 'must be below sample_period_s')
        return cls(sample_period_s=p['sample_period_s'],
                   sample_phase_s=p['sample_phase_s'],
                   sample_time_noise_sigma_s=p['sample_time_noise_3sigma_s'] / 3.0,
                   systematic_delay_s=p['systematic_delay_s'],
                   clock_period_error_s=p['dispersion.clock_period_error_s'],
                   time_tag_bias_s=p['dispersion.time_tag_bias_s'])


def resolve_cache_dir(configured: str) -> Path:
    """The LOWFS cache directory: the parameter if set, else $STARSHADE_CACHE_DIR, else the default."""
    if configured:
        return Path(configured).expanduser()
    env = os.environ.get(CACHE_ENV_VAR, '')
    return Path(env).expanduser() if env else DEFAULT_CACHE_DIR.expanduser()


@dataclass(frozen=True)
class ShearConfig:
    """Validated shear sensor parameters: the model chosen, its timing and its error model."""
    sensor_model: str
    timing: TimingConfig
    best_sigma_3_m: float           # conservative model, m
    sigma_reported_at: str          # conservative model: 'measured' or 'truth' (offset)
    band: str                       # image model
    star_magnitude: float
    spot_snr: float                 # 0 = from the star magnitude
    exposure_s: float
    library_extent_m: float
    library_step_m: float
    reject_sigma_3_m: float
    cache_dir: Path

    @classmethod
    def from_params(cls, p: dict[str, Any]) -> ShearConfig:
        """Build from a dict returned by `validate(PARAMS, raw)`; cross-field checks raise ParameterError naming the key."""
        if p['image.library_step_m'] * 4 > p['image.library_extent_m']:
            raise ParameterError('image.library_step_m',
                                 'library needs at least 4 steps on each side of zero')
        return cls(sensor_model=p['sensor_model'],
                   timing=TimingConfig.from_params(p),
                   best_sigma_3_m=p['conservative.best_sigma_3_m'],
                   sigma_reported_at=p['conservative.sigma_reported_at'],
                   band=p['image.band'],
                   star_magnitude=p['image.star_magnitude'],
                   spot_snr=p['image.spot_snr'],
                   exposure_s=p['image.exposure_s'],
                   library_extent_m=p['image.library_extent_m'],
                   library_step_m=p['image.library_step_m'],
                   reject_sigma_3_m=p['image.reject_sigma_3_m'],
                   cache_dir=resolve_cache_dir(p['image.cache_dir']))


@dataclass(frozen=True)
class RangeConfig:
    """Validated range sensor parameters: timing and noise."""
    timing: TimingConfig
    sigma_m: float                  # 1σ, m

    @classmethod
    def from_params(cls, p: dict[str, Any]) -> RangeConfig:
        """Build from a dict returned by `validate(PARAMS, raw)`; cross-field checks raise ParameterError naming the key."""
        return cls(timing=TimingConfig.from_params(p), sigma_m=p['sigma_3_m'] / 3.0)


@dataclass(frozen=True)
class AttitudeSensorConfig:
    """Validated attitude sensor parameters: attitude and rate noise."""
    attitude_sigma_rad: float       # 1σ per axis, rad
    rate_sigma_rad_s: float         # 1σ per axis, rad/s

    @classmethod
    def from_params(cls, p: dict[str, Any]) -> AttitudeSensorConfig:
        """Build from a dict returned by `validate(PARAMS, raw)`; cross-field checks raise ParameterError naming the key."""
        return cls(attitude_sigma_rad=p['attitude_sigma_3_arcsec'] / 3.0 * ARCSEC_TO_RAD,
                   rate_sigma_rad_s=p['rate_sigma_3_deg_s'] / 3.0 * DEG_TO_RAD)


# Settable in flight (see starshade_gnc.config): the range noise level, which the core reads at
# every sample. The shear and attitude models precompute from their noise levels: read-only.
RANGE_PARAMS = mark_live(RANGE_PARAMS, 'sigma_3_m')
