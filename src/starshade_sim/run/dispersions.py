"""Per-run Monte Carlo dispersions (seeds' tables, "kept constant within a run"): drawn once per
run from the run seed alone and handed to the nodes as `dispersion.*` / `initial.*` parameters.

Common random numbers: every drawn quantity has a random stream of its own, named after it
(`component_rng(seed, 'dispersions/<name>')`), and is drawn as standard normals (or uniforms)
scaled by its 3σ afterwards. So zeroing one factor's 3σ (one-factor-at-a-time sensitivity runs),
switching a dispersion off, or adding a new one leaves every other draw of the run unchanged, and
two scenarios flown on the same run seed see identical values for every dispersion they share.
Angle biases are tilts along two axes perpendicular to each thruster's direction
(`spacecraft.tilted_directions`); each component has σ = (3σ/3)/√2 so the RMS tilt angle is 3σ/3.
The spin and precession phases of the prescribed attitude are uniform on [0°, 360°): the seeds
prescribe a worst-case attitude motion, not its phase, which no one controls.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from starshade_msgs_py.params import ParamSpec, component_rng
from starshade_msgs_py.topics import NODE_ALLOCATOR, NODE_ENV, NODE_RANGE, NODE_SHEAR
from starshade_msgs_py.types import N_THRUSTERS, Truth

_P = ParamSpec
DISPERSION_PARAMS: tuple[ParamSpec, ...] = (
    _P('enabled', True, 'draw per-run dispersions (false = every run nominal)'),
    _P('initial_lateral_position_3sigma_m', 0.7, 'true initial lateral position, per axis (m, 3σ)', minimum=0.0),
    _P('initial_lateral_velocity_3sigma_mps', 0.0075, 'true initial lateral velocity, per axis (m/s, 3σ)',
       minimum=0.0),
    _P('initial_longitudinal_position_3sigma_m', 150e3, 'true initial longitudinal position (m, 3σ)', minimum=0.0),
    _P('initial_longitudinal_velocity_3sigma_mps', 0.2, 'true initial longitudinal velocity (m/s, 3σ)',
       minimum=0.0),
    _P('propellant_mass_3sigma_kg', 50.0, 'true minus known propellant mass (kg, 3σ)', minimum=0.0),
    _P('thrust_magnitude_bias_known_3sigma', 0.01, 'per-thruster force bias known on board (fraction, 3σ)',
       minimum=0.0, maximum=0.5),
    _P('thrust_magnitude_bias_unknown_3sigma', 0.02, 'per-thruster force bias unknown on board (fraction, 3σ)',
       minimum=0.0, maximum=0.5),
    _P('thrust_angle_bias_known_3sigma_deg', 1.0, 'per-thruster direction bias known on board (deg, 3σ)',
       minimum=0.0, maximum=20.0),
    _P('thrust_angle_bias_unknown_3sigma_deg', 0.75, 'per-thruster direction bias unknown on board (deg, 3σ)',
       minimum=0.0, maximum=20.0),
    _P('sensor_clock_period_3sigma_s', 0.010, 'shear/range mean sample period error (s, 3σ)', minimum=0.0,
       maximum=0.5),
    _P('sensor_time_tag_3sigma_s', 0.100, 'shear/range time-tag bias (s, 3σ)', minimum=0.0, maximum=5.0),
    _P('estimate_lateral_position_3sigma_m', 0.3, 'initial estimate error, lateral position per axis (m, 3σ)',
       minimum=0.0),
    _P('estimate_longitudinal_position_3sigma_m', 500.0, 'initial estimate error, longitudinal position (m, 3σ)',
       minimum=0.0),
    _P('estimate_lateral_velocity_3sigma_mps', 0.0003,
       'initial estimate error, lateral velocity per axis (m/s, 3σ)', minimum=0.0),
    _P('estimate_longitudinal_velocity_3sigma_mps', 0.2,
       'initial estimate error, longitudinal velocity (m/s, 3σ)', minimum=0.0),
    _P('estimate_acceleration_3sigma_mps2', 3e-6, 'initial estimate error, acceleration per axis (m/s², 3σ)',
       minimum=0.0),
    _P('attitude_phases_uniform', True,
       'draw the spin and precession phases of the prescribed attitude uniformly on [0°, 360°) per run '
       '(false: both 0, the phase the scenario gives)'),
)

# The factors a sensitivity study switches off one at a time: name -> the 3σ keys it zeroes.
FACTORS: dict[str, tuple[str, ...]] = {
    'initial_state': ('initial_lateral_position_3sigma_m', 'initial_lateral_velocity_3sigma_mps',
                      'initial_longitudinal_position_3sigma_m', 'initial_longitudinal_velocity_3sigma_mps'),
    'mass_knowledge': ('propellant_mass_3sigma_kg',),
    'thruster_magnitude_bias': ('thrust_magnitude_bias_known_3sigma', 'thrust_magnitude_bias_unknown_3sigma'),
    'thruster_angle_bias': ('thrust_angle_bias_known_3sigma_deg', 'thrust_angle_bias_unknown_3sigma_deg'),
    'sensor_timing': ('sensor_clock_period_3sigma_s', 'sensor_time_tag_3sigma_s'),
    'initial_estimate': ('estimate_lateral_position_3sigma_m', 'estimate_longitudinal_position_3sigma_m',
                         'estimate_lateral_velocity_3sigma_mps', 'estimate_longitudinal_velocity_3sigma_mps',
                         'estimate_acceleration_3sigma_mps2'),
    'attitude_phase': ('attitude_phases_uniform',),
}


def off_value(key: str) -> Any:
    """The value of a dispersion key that switches its draw off: False for a switch, 0 for a 3σ."""
    default = next(s.default for s in DISPERSION_PARAMS if s.name == key)
    return False if isinstance(default, bool) else 0.0


@dataclass
class RunDraw:
    """One run's drawn dispersions: per-node parameters plus the estimate errors, which become
    parameters only once the true initial state is known (`initial_estimate_params`)."""
    node_params: dict[str, dict[str, Any]]
    estimate_error: np.ndarray      # (9,) [position, velocity, acceleration] in F

    def initial_estimate_params(self, truth: Truth) -> dict[str, list[float]]:
        """The estimator's initial-estimate parameters: the truth plus the drawn error."""
        e = self.estimate_error
        return {
            'initial.position_m': (truth.relative.position + e[0:3]).tolist(),
            'initial.velocity_mps': (truth.relative.velocity + e[3:6]).tolist(),
            'initial.acceleration_mps2': (truth.relative_accel.acceleration + e[6:9]).tolist(),
        }


def draw(dispersions: dict[str, Any], seed: int) -> RunDraw:
    """Draw one run's dispersions from its seed.

    Parameters
    ----------
    dispersions : dict
        The validated `dispersions` section of a scenario (3σ values and switches).
    seed : int
        The run seed.

    Returns
    -------
    RunDraw
        Per-node parameters and the initial-estimate error; each quantity from its own stream.
    """
    on = bool(dispersions['enabled'])
    d = {k: (v if on else (False if isinstance(v, bool) else 0.0 * v)) for k, v in dispersions.items()
         if k != 'enabled'}

    def normal(name: str, shape, three_sigma):
        return component_rng(seed, f'dispersions/{name}').standard_normal(shape) * (three_sigma / 3.0)

    lat_p, lat_v = d['initial_lateral_position_3sigma_m'], d['initial_lateral_velocity_3sigma_mps']
    pos = normal('initial_position', 3, 1.0) * np.array([lat_p, lat_p, d['initial_longitudinal_position_3sigma_m']])
    vel = normal('initial_velocity', 3, 1.0) * np.array([lat_v, lat_v, d['initial_longitudinal_velocity_3sigma_mps']])
    mass = float(normal('propellant_mass', (), d['propellant_mass_3sigma_kg']))
    mag_known = normal('thrust_magnitude_bias_known', N_THRUSTERS, d['thrust_magnitude_bias_known_3sigma'])
    mag_unknown = normal('thrust_magnitude_bias_unknown', N_THRUSTERS, d['thrust_magnitude_bias_unknown_3sigma'])
    tilt = np.radians(1.0) / np.sqrt(2.0)
    ang_known = normal('thrust_angle_bias_known', 2 * N_THRUSTERS, d['thrust_angle_bias_known_3sigma_deg'] * tilt)
    ang_unknown = normal('thrust_angle_bias_unknown', 2 * N_THRUSTERS,
                         d['thrust_angle_bias_unknown_3sigma_deg'] * tilt)
    timing = {node: (float(normal(f'clock_period_error/{node}', (), d['sensor_clock_period_3sigma_s'])),
                     float(normal(f'time_tag_bias/{node}', (), d['sensor_time_tag_3sigma_s'])))
              for node in (NODE_SHEAR, NODE_RANGE)}
    lp, vp = d['estimate_lateral_position_3sigma_m'], d['estimate_lateral_velocity_3sigma_mps']
    est_sigma3 = np.array([lp, lp, d['estimate_longitudinal_position_3sigma_m'],
                           vp, vp, d['estimate_longitudinal_velocity_3sigma_mps'],
                           *([d['estimate_acceleration_3sigma_mps2']] * 3)])
    estimate_error = normal('initial_estimate', 9, 1.0) * est_sigma3
    phases = component_rng(seed, 'dispersions/attitude_phases').uniform(0.0, 360.0, 2)
    if not d['attitude_phases_uniform']:
        phases = np.zeros(2)

    known = {'dispersion.thrust_magnitude_bias_known': mag_known.tolist(),
             'dispersion.thrust_angle_bias_known_rad': ang_known.tolist()}
    node_params = {
        NODE_ENV: {
            'dispersion.initial_position_offset_m': pos.tolist(),
            'dispersion.initial_velocity_offset_mps': vel.tolist(),
            'dispersion.propellant_mass_error_kg': mass,
            'dispersion.thrust_magnitude_bias_unknown': mag_unknown.tolist(),
            'dispersion.thrust_angle_bias_unknown_rad': ang_unknown.tolist(),
            'dispersion.spin_phase_deg': float(phases[0]),
            'dispersion.precession_phase_deg': float(phases[1]),
            **known,
        },
        NODE_ALLOCATOR: dict(known),
        **{node: {'dispersion.clock_period_error_s': period, 'dispersion.time_tag_bias_s': tag}
           for node, (period, tag) in timing.items()},
    }
    return RunDraw(node_params, estimate_error)
