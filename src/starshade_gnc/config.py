"""Parameters of the GNC cores (estimator, deadband controller, thrust allocator) and their frozen
config dataclasses.

Values come from the seeds' parameter table (docs/design.md sections 6 and 7). Per-run values the flight
software knows (the initial estimate, the known thruster biases) are drawn by
`starshade_sim.run.dispersions` and handed in as parameters; the cores never draw anything and hold no
random generator, so the same inputs always give the same outputs.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from starshade_msgs_py.params import ParameterError, ParamSpec, mark_live
from starshade_msgs_py.spacecraft import THRUSTER_PARAMS, ThrusterLayout, layout_from_params
from starshade_msgs_py.types import N_THRUSTERS

DEG_TO_RAD = math.pi / 180.0

_DELAY = ParamSpec('command_delay_s', 1.0,
                   'nominal delay from a command tick to the start of thrust (s); the flight software '
                   'knows only this nominal value', minimum=0.0, maximum=10.0)

# ----------------------------------------------------------------------------- estimator

ESTIMATOR_PARAMS: tuple[ParamSpec, ...] = (
    _DELAY,
    ParamSpec('estimate_delta_v_scale', False,
              'addition beyond the seeds: carry a hidden 10th state, the Δv scale k = realised / '
              'commanded Δv (mainly the on-board mass error, the seeds\' driving error source), '
              'learnt from the velocity change of every burn; false = the seeds\' 9-state filter, '
              'which counts the mass error as per-burn Δv magnitude noise'),
    ParamSpec('sensor_delay_compensation.enabled', False,
              'addition beyond the seeds: subtract sensor_delay_compensation.delay_s from every '
              'shear and range time tag (a ground-calibrated sensor delay); false = the seeds\' '
              '"systematic delay, unknown": samples are processed at their tags, 1 s late'),
    ParamSpec('sensor_delay_compensation.delay_s', 1.0,
              'calibrated shear/range delay from the true sample instant to the tag (s), used only '
              'with sensor_delay_compensation.enabled', minimum=0.0, maximum=30.0),
    ParamSpec('state_period_s', 60.0,
              'publish the full filter state (every state, the Δv scale included, and the whole '
              'covariance) on /diagnostics as a `state` event every this many seconds of sim time, '
              'for a restarted estimator to resume from (s); 0 = never', minimum=0.0, maximum=86400.0),
    ParamSpec('initial.position_m', [0.0, 0.0, 38.8e6],
              'initial position estimate in F (m): truth + the drawn initial error', length=3,
              minimum=-1e10, maximum=1e10),
    ParamSpec('initial.velocity_mps', [0.0, 0.0, 0.0], 'initial velocity estimate in F (m/s)', length=3,
              minimum=-1e3, maximum=1e3),
    ParamSpec('initial.acceleration_mps2', [0.0, 0.0, 0.0],
              'initial non-thrust acceleration estimate in F (m/s²)', length=3, minimum=-1.0, maximum=1.0),
    ParamSpec('initial.lateral_position_3sigma_m', 0.3, 'initial lateral position uncertainty, 3σ per axis (m)',
              minimum=1e-6, maximum=1e6),
    ParamSpec('initial.longitudinal_position_3sigma_m', 500.0,
              'initial longitudinal position uncertainty, 3σ (m)', minimum=1e-6, maximum=1e9),
    ParamSpec('initial.lateral_velocity_3sigma_mps', 0.3e-3,
              'initial lateral velocity uncertainty, 3σ per axis (m/s)', minimum=1e-9, maximum=100.0),
    ParamSpec('initial.longitudinal_velocity_3sigma_mps', 0.2,
              'initial longitudinal velocity uncertainty, 3σ (m/s)', minimum=1e-9, maximum=1e3),
    ParamSpec('initial.acceleration_3sigma_mps2', 3e-6,
              'initial acceleration uncertainty, 3σ per axis (m/s²)', minimum=1e-12, maximum=1.0),
    ParamSpec('process.jerk_psd', 1e-18,
              'power spectral density of the white jerk driving the constant-acceleration model, '
              'per axis (m²/s⁵). 1e-18 lets the acceleration wander √(q·T) ≈ 0.03 µm/s² per 1000 s '
              '(0.15 µm/s² per 6 h): the worst-case differential gravity turns by ~0.86° (~0.23 µm/s², '
              'a ramp of ~0.011 µm/s² per 1000 s) over 6 h, and with 1e-19 the filter lagged that '
              'ramp by ~1σ in closed-loop runs', minimum=0.0, maximum=1e-6),
    ParamSpec('process.velocity_psd', 1e-14,
              'power spectral density of a small white acceleration noise, per axis (m²/s³), covering '
              'unmodelled small forces', minimum=0.0, maximum=1e-3),
    ParamSpec('burn.max_delta_v_mps', 0.1,
              'commanded Δv above this norm (m/s) is implausible: not applied, reported', minimum=1e-6,
              maximum=100.0),
    ParamSpec('burn.mass_knowledge_3sigma_kg', 50.0,
              'on-board mass knowledge error, 3σ (kg), a per-run bias: part of the Δv magnitude noise '
              'of every burn in the 9-state filter; the prior uncertainty of the Δv scale with '
              'estimate_delta_v_scale', minimum=0.0, maximum=1e4),
    ParamSpec('burn.nominal_mass_kg', 1300.0,
              'spacecraft mass used to turn the mass error into a Δv fraction (kg)', minimum=1.0, maximum=1e6),
    ParamSpec('burn.magnitude_3sigma_fraction', 0.0224,
              'Δv magnitude execution error per burn, 3σ fraction: RSS of the unknown 2 % thruster bias '
              '(which thrusters fire changes with the spin phase) and the 1 % per-burn variation, '
              'conservatively without averaging over thrusters', minimum=0.0, maximum=1.0),
    ParamSpec('burn.angle_3sigma_rad', 0.75 * DEG_TO_RAD + 0.1 * DEG_TO_RAD,
              'Δv direction execution error, 3σ (rad): unknown 0.75° bias + 0.1° variation', minimum=0.0,
              maximum=1.0),
    ParamSpec('burn.attitude_hold_3sigma_deg', 7.5,
              'Δv direction error from the seeds\' allocator holding the attitude measured at command '
              'time while the body spins (2°/s, known) through the 1 s delay and half a burn: a turn '
              'of ~2.5° about the spin axis at every burn. Counted as across-track burn noise whose σ '
              'equals that turn (3σ = 7.5°), the smallest zero-mean noise that covers a bias; '
              'set 0 with thrust_allocator.predict_attitude, which removes the turn', minimum=0.0,
              maximum=90.0),
    ParamSpec('burn.velocity_floor_3sigma_mps', 2e-5,
              'Δv error floor per axis, 3σ (m/s): minimum on-time and quantization residuals', minimum=0.0,
              maximum=1.0),
    ParamSpec('burn.window_s', 0.6,
              'duration after the nominal thrust start during which measurements are not used (s); '
              'lateral burns last < 0.5 s', minimum=0.0, maximum=10.0),
    ParamSpec('burn.margin_s', 0.2,
              'margin on both sides of the burn window (s): thrust delay variation (50 ms 3σ) and '
              'time-tag errors (100 ms 3σ)', minimum=0.0, maximum=5.0),
    ParamSpec('gate.max_shear_m', 20.0, 'shear measurements with |component| above this are absurd (m)',
              minimum=0.01, maximum=1e6),
    ParamSpec('gate.min_range_m', 1e6, 'range measurements below this are absurd (m)', minimum=0.0,
              maximum=1e12),
    ParamSpec('gate.max_range_m', 2e8, 'range measurements above this are absurd (m)', minimum=1.0,
              maximum=1e12),
    ParamSpec('gate.max_sigma_shear_m', 10.0,
              'shear measurements with a stated σ above this are absurd (m)', minimum=1e-6, maximum=1e6),
    ParamSpec('gate.max_sigma_range_m', 1e5,
              'range measurements with a stated σ above this are absurd (m)', minimum=1e-6, maximum=1e9),
    ParamSpec('gate.nis_shear', 25.0,
              'χ²(2) innovation gate for shear (normalised innovation squared); 25 ≈ 4e-6 false-rejection '
              'probability', minimum=1.0, maximum=1e6),
    ParamSpec('gate.nis_range', 25.0,
              'χ²(1) innovation gate for range; 25 ≈ 6e-7 false-rejection probability', minimum=1.0,
              maximum=1e6),
    ParamSpec('gate.reopen_after', 30,
              'after this many consecutive χ² rejections of one sensor the filter assumes it is itself '
              'wrong: it resets that sensor\'s axes to the initial uncertainty and accepts the sample',
              minimum=1, maximum=100000),
    ParamSpec('gate.late_tolerance_s', 0.25,
              'a measurement tagged up to this much before the filter time is processed at the filter '
              'time (error ≤ speed × tolerance, negligible); older ones are rejected (s)',
              minimum=0.0, maximum=10.0),
    ParamSpec('gate.future_tolerance_s', 0.25,
              'a measurement tagged up to this much after the tick time (the per-run time-tag bias, '
              '100 ms 3σ, can put a tag ahead of the flight software\'s clock) is processed at the '
              'tick time; later ones are rejected (s)', minimum=0.0, maximum=10.0),
    ParamSpec('gate.max_age_s', 10.0,
              'measurements tagged more than this before the current tick are stale and rejected (s)',
              minimum=0.1, maximum=1e4),
)


@dataclass(frozen=True)
class EstimatorConfig:
    """Estimator configuration; see ESTIMATOR_PARAMS for meanings and units."""
    command_delay_s: float
    estimate_delta_v_scale: bool
    compensate_sensor_delay: bool
    sensor_delay_s: float
    initial_position: np.ndarray        # (3,) m, F
    initial_velocity: np.ndarray        # (3,) m/s, F
    initial_acceleration: np.ndarray    # (3,) m/s², F
    initial_covariance: np.ndarray      # (9, 9), order [p, v, a]
    jerk_psd: float
    velocity_psd: float
    max_delta_v_mps: float
    mass_fraction_sigma: float          # 1σ prior of the Δv scale (mass knowledge, fraction)
    magnitude_sigma: float              # 1σ Δv magnitude execution fraction
    angle_sigma_rad: float              # 1σ Δv direction error
    attitude_hold_sigma_rad: float      # 1σ Δv direction error of the attitude-holding allocator
    velocity_floor_sigma: float         # 1σ per axis, m/s
    burn_window_s: float
    burn_margin_s: float
    max_shear_m: float
    min_range_m: float
    max_range_m: float
    max_sigma_shear_m: float
    max_sigma_range_m: float
    nis_shear: float
    nis_range: float
    reopen_after: int
    late_tolerance_s: float
    future_tolerance_s: float
    max_age_s: float
    state_period_s: float = 60.0     # s of sim time between `state` events; 0 = none

    @classmethod
    def from_params(cls, p: dict[str, Any]) -> EstimatorConfig:
        """Build from a dict returned by `validate(PARAMS, raw)`; cross-field checks raise ParameterError naming the key."""
        if p['gate.min_range_m'] >= p['gate.max_range_m']:
            raise ParameterError('gate.min_range_m', 'must be below gate.max_range_m')
        if p['gate.late_tolerance_s'] >= p['gate.max_age_s']:
            raise ParameterError('gate.late_tolerance_s', 'must be below gate.max_age_s')
        lat_p = p['initial.lateral_position_3sigma_m'] / 3.0
        lon_p = p['initial.longitudinal_position_3sigma_m'] / 3.0
        lat_v = p['initial.lateral_velocity_3sigma_mps'] / 3.0
        lon_v = p['initial.longitudinal_velocity_3sigma_mps'] / 3.0
        acc = p['initial.acceleration_3sigma_mps2'] / 3.0
        sig = np.array([lat_p, lat_p, lon_p, lat_v, lat_v, lon_v, acc, acc, acc])
        return cls(
            command_delay_s=p['command_delay_s'],
            estimate_delta_v_scale=p['estimate_delta_v_scale'],
            compensate_sensor_delay=p['sensor_delay_compensation.enabled'],
            sensor_delay_s=p['sensor_delay_compensation.delay_s'],
            initial_position=np.array(p['initial.position_m'], dtype=float),
            initial_velocity=np.array(p['initial.velocity_mps'], dtype=float),
            initial_acceleration=np.array(p['initial.acceleration_mps2'], dtype=float),
            initial_covariance=np.diag(sig ** 2),
            jerk_psd=p['process.jerk_psd'],
            velocity_psd=p['process.velocity_psd'],
            max_delta_v_mps=p['burn.max_delta_v_mps'],
            mass_fraction_sigma=p['burn.mass_knowledge_3sigma_kg'] / 3.0 / p['burn.nominal_mass_kg'],
            magnitude_sigma=p['burn.magnitude_3sigma_fraction'] / 3.0,
            angle_sigma_rad=p['burn.angle_3sigma_rad'] / 3.0,
            attitude_hold_sigma_rad=p['burn.attitude_hold_3sigma_deg'] / 3.0 * DEG_TO_RAD,
            velocity_floor_sigma=p['burn.velocity_floor_3sigma_mps'] / 3.0,
            burn_window_s=p['burn.window_s'],
            burn_margin_s=p['burn.margin_s'],
            max_shear_m=p['gate.max_shear_m'],
            min_range_m=p['gate.min_range_m'],
            max_range_m=p['gate.max_range_m'],
            max_sigma_shear_m=p['gate.max_sigma_shear_m'],
            max_sigma_range_m=p['gate.max_sigma_range_m'],
            nis_shear=p['gate.nis_shear'],
            nis_range=p['gate.nis_range'],
            reopen_after=p['gate.reopen_after'],
            late_tolerance_s=p['gate.late_tolerance_s'],
            future_tolerance_s=p['gate.future_tolerance_s'],
            max_age_s=p['gate.max_age_s'],
            state_period_s=p['state_period_s'],
        )


# ----------------------------------------------------------------------------- controller

CONTROLLER_PARAMS: tuple[ParamSpec, ...] = (
    _DELAY,
    ParamSpec('enabled', True, 'false: never burn (deliberate requirement-violation runs)'),
    ParamSpec('control_radius_m', 1.0, 'lateral control requirement radius (m)', minimum=1e-3, maximum=100.0),
    ParamSpec('inner_threshold_m', 0.7,
              'inner threshold radius (m): burn if beyond it, moving outward, on the acceleration side',
              minimum=1e-3, maximum=100.0),
    ParamSpec('outer_threshold_m', 0.9, 'outer threshold radius (m): burn if beyond it and moving outward',
              minimum=1e-3, maximum=100.0),
    ParamSpec('targeting_radius_m', 0.7,
              'radius R of the circle the drift parabola is made tangent to (m); the ideal drift is '
              '4√(R/a)', minimum=1e-3, maximum=100.0),
    ParamSpec('min_accel_mps2', 1e-7,
              'lateral acceleration estimates below this (m/s²) are raised to it for planning, so the '
              'nondimensionalisation stays finite', minimum=1e-12, maximum=1.0),
    ParamSpec('min_burn_interval_s', 10.0,
              'no burn within this time (s) after the previous one; must exceed command_delay_s (the '
              'estimate at the thrust start is still pre-burn)', minimum=0.0, maximum=1e4),
    ParamSpec('calibration.enabled', False,
              'addition beyond the seeds (their "readily addressed with calibration", future work): '
              'learn the ratio realised/commanded lateral Δv (mainly the on-board mass error, the '
              'driving error source) from the estimated velocity after each burn, and divide later '
              'commands by it'),
    ParamSpec('calibration.delay_s', 300.0,
              'time after a burn\'s thrust start at which its realised Δv is measured (s): long enough '
              'for the estimator to re-learn the velocity, shorter than a drift', minimum=10.0, maximum=1e4),
    ParamSpec('calibration.gain', 0.3,
              'weight of each new ratio measurement in the running Δv scale estimate', minimum=0.0, maximum=1.0),
    ParamSpec('calibration.max_error', 0.15,
              'ratio measurements (and the scale) further than this from 1 are implausible and ignored '
              '(clamped)', minimum=0.0, maximum=0.5),
    ParamSpec('rate_deadzone_mps', 0.1,
              'longitudinal rate damping only when |v_z| exceeds this (m/s)', minimum=0.0, maximum=100.0),
    ParamSpec('longitudinal_cap_fraction', 0.5,
              'longitudinal Δv never exceeds this fraction of the same burn\'s lateral Δv', minimum=0.0,
              maximum=10.0),
)


@dataclass(frozen=True)
class ControllerConfig:
    """Deadband controller configuration; see CONTROLLER_PARAMS for meanings and units."""
    command_delay_s: float
    enabled: bool
    control_radius_m: float
    inner_threshold_m: float
    outer_threshold_m: float
    targeting_radius_m: float
    min_accel_mps2: float
    min_burn_interval_s: float
    rate_deadzone_mps: float
    longitudinal_cap_fraction: float
    calibration_enabled: bool
    calibration_delay_s: float
    calibration_gain: float
    calibration_max_error: float

    @classmethod
    def from_params(cls, p: dict[str, Any]) -> ControllerConfig:
        """Build from a dict returned by `validate(PARAMS, raw)`; cross-field checks raise ParameterError naming the key."""
        if not p['inner_threshold_m'] < p['outer_threshold_m']:
            raise ParameterError('inner_threshold_m', 'must be below outer_threshold_m')
        if not p['outer_threshold_m'] <= p['control_radius_m']:
            raise ParameterError('outer_threshold_m', 'must not exceed control_radius_m')
        if not p['targeting_radius_m'] <= p['outer_threshold_m']:
            raise ParameterError('targeting_radius_m', 'must not exceed outer_threshold_m')
        if not p['min_burn_interval_s'] > p['command_delay_s']:
            # The estimate of the tick at which a burn starts is still the pre-burn state.
            raise ParameterError('min_burn_interval_s', 'must exceed command_delay_s')
        return cls(**{k: p[k.replace('calibration_', 'calibration.')] for k in cls.__dataclass_fields__})


# ----------------------------------------------------------------------------- allocator

ALLOCATOR_PARAMS: tuple[ParamSpec, ...] = (
    _DELAY,
    *THRUSTER_PARAMS,
    ParamSpec('predict_attitude', False,
              'addition beyond the seeds: allocate in the body frame predicted at thrust start (the '
              'measured attitude propagated with the measured rate through the command delay) and '
              'correct each thruster for the spin during its own firing; false = the seeds\' QPCAP, '
              'which "assumes (constant) attitude during burns despite spin and thruster delay": the '
              'attitude measured at command time, held through delay and burn'),
    ParamSpec('min_on_time_s', 0.00525, 'shortest on-time the flight software commands (s)', minimum=0.0,
              maximum=1.0),
    ParamSpec('quantization_s', 0.0005, 'on-time quantum (s); commanded on-times are multiples of it',
              minimum=1e-6, maximum=0.1),
    ParamSpec('max_on_time_s', 0.9,
              'longest on-time of one thruster in one burn (s): a burn must end before the next tick',
              minimum=0.01, maximum=100.0),
    ParamSpec('max_delta_v_mps', 0.1, 'commands with a larger Δv norm (m/s) are implausible and rejected',
              minimum=1e-6, maximum=100.0),
    ParamSpec('torque_weight_m', 1.0,
              'weight of the torque residual relative to the force residual in the QP (1/m: N·m·s × '
              'this is compared with N·s)', minimum=1e-6, maximum=1e3),
    ParamSpec('propellant_weight', 0.01,
              'linear QP cost per second of on-time, relative to the squared impulse residual (N²·s). '
              '0.01 biases the impulse by only ~1e-4 N·s yet outweighs the QP\'s regularisation, so the '
              'most aligned thrusters are used (~8 % less propellant than at 1e-3; larger values gave '
              'no further saving and worse direction trims)', minimum=0.0, maximum=1e3),
    ParamSpec('dispersion.thrust_magnitude_bias_known', [0.0] * N_THRUSTERS,
              'known per-run thrust magnitude bias of each thruster (fraction: force = nominal × (1 + b))',
              length=N_THRUSTERS, minimum=-0.5, maximum=0.5),
    ParamSpec('dispersion.thrust_angle_bias_known_rad', [0.0] * (2 * N_THRUSTERS),
              'known per-run thrust direction tilts, 16 × (e1, e2) flattened (rad), applied with '
              'spacecraft.tilted_directions', length=2 * N_THRUSTERS, minimum=-0.2, maximum=0.2),
)


@dataclass(frozen=True)
class AllocatorConfig:
    """Thrust allocator configuration; see ALLOCATOR_PARAMS for meanings and units."""
    command_delay_s: float
    predict_attitude: bool
    layout: ThrusterLayout
    dry_mass_kg: float
    propellant_kg: float
    min_on_time_s: float
    quantization_s: float
    max_on_time_s: float
    max_delta_v_mps: float
    torque_weight_m: float
    propellant_weight: float
    magnitude_bias_known: np.ndarray    # (16,)
    angle_bias_known_rad: np.ndarray    # (16, 2)

    @classmethod
    def from_params(cls, p: dict[str, Any]) -> AllocatorConfig:
        """Build from a dict returned by `validate(PARAMS, raw)`; cross-field checks raise ParameterError naming the key."""
        if p['min_on_time_s'] >= p['max_on_time_s']:
            raise ParameterError('min_on_time_s', 'must be below max_on_time_s')
        if p['quantization_s'] > p['max_on_time_s']:
            raise ParameterError('quantization_s', 'must not exceed max_on_time_s')
        return cls(
            command_delay_s=p['command_delay_s'],
            predict_attitude=p['predict_attitude'],
            layout=layout_from_params(p),
            dry_mass_kg=p['mass.dry_kg'],
            propellant_kg=p['mass.propellant_kg'],
            min_on_time_s=p['min_on_time_s'],
            quantization_s=p['quantization_s'],
            max_on_time_s=p['max_on_time_s'],
            max_delta_v_mps=p['max_delta_v_mps'],
            torque_weight_m=p['torque_weight_m'],
            propellant_weight=p['propellant_weight'],
            magnitude_bias_known=np.array(p['dispersion.thrust_magnitude_bias_known'], dtype=float),
            angle_bias_known_rad=np.array(p['dispersion.thrust_angle_bias_known_rad'],
                                          dtype=float).reshape(N_THRUSTERS, 2),
        )


# Settable in flight (`ros2 param set`, `run_formation.py --set-at`): what a tuning engineer
# touches and the core reads afresh at every step. Everything else is read-only mid-run.
ESTIMATOR_PARAMS = mark_live(
    ESTIMATOR_PARAMS, 'process.jerk_psd', 'process.velocity_psd', 'burn.max_delta_v_mps',
    'burn.magnitude_3sigma_fraction', 'burn.angle_3sigma_rad', 'burn.velocity_floor_3sigma_mps',
    'burn.window_s', 'burn.margin_s', 'gate.max_shear_m', 'gate.min_range_m', 'gate.max_range_m',
    'gate.max_sigma_shear_m', 'gate.max_sigma_range_m', 'gate.nis_shear', 'gate.nis_range', 'gate.reopen_after')
CONTROLLER_PARAMS = mark_live(
    CONTROLLER_PARAMS, 'enabled', 'control_radius_m', 'inner_threshold_m', 'outer_threshold_m',
    'targeting_radius_m', 'min_accel_mps2', 'min_burn_interval_s', 'calibration.gain', 'calibration.max_error',
    'rate_deadzone_mps', 'longitudinal_cap_fraction')
ALLOCATOR_PARAMS = mark_live(ALLOCATOR_PARAMS, 'max_delta_v_mps', 'propellant_weight')
