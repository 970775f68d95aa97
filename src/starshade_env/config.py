"""Parameters of the environment truth model and their validated, frozen form.

Values come from the seeds' parameter tables (docs/design.md). Per-run dispersions are
parameters named `dispersion.*` (drawn by the simulation, default 0); per-event randomness
(command-to-thrust delay, per-burn magnitude and angle variation) comes from the Generator given
to `Environment`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from starshade_msgs_py.params import ParameterError, ParamSpec, validate
from starshade_msgs_py.spacecraft import THRUSTER_PARAMS, ThrusterLayout, layout_from_params, tilted_directions
from starshade_msgs_py.types import N_THRUSTERS

# DE421 covers JD 2414864.5 .. 2471184.5; keep a margin for a run of several days.
_JD_MIN, _JD_MAX = 2415000.5, 2471000.5

PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec('epoch_tdb_jd', 2461406.5,
              'epoch of sim time 0 as a TDB Julian date (days); default 2027-01-01 00:00 TDB',
              minimum=_JD_MIN, maximum=_JD_MAX),
    ParamSpec('ephemeris.step_s', 360.0,
              'grid step of the tabulated DE421 ephemeris, interpolated by cubic Hermite (s)',
              minimum=10.0, maximum=3600.0),
    # Telescope orbit: linear CR3BP Lissajous about Sun-(Earth+Moon) L2, rotating frame x from the
    # Sun to the Earth-Moon barycentre, z along its orbital angular momentum.
    ParamSpec('orbit.ax_m', 2.72e8,
              'in-plane Lissajous amplitude along the Sun-Earth line (m); y amplitude = kappa·ax '
              '(kappa ~3.19, so ~8.7e8 m). Default: the telescope is ~1.21e9 m from Earth at '
              'in-plane phase 0 for the default epoch', minimum=0.0, maximum=1.0e9),
    ParamSpec('orbit.az_m', 3.0e8, 'out-of-plane Lissajous amplitude (m)', minimum=0.0, maximum=1.0e9),
    ParamSpec('orbit.inplane_phase_deg', 0.0,
              'in-plane Lissajous phase at epoch (deg); 0 = on the Sun-Earth line, closest to Earth '
              '(worst case), 90 = at maximum y excursion', minimum=-360.0, maximum=360.0),
    ParamSpec('orbit.outofplane_phase_deg', 0.0,
              'out-of-plane Lissajous phase at epoch (deg); 0 = crossing the ecliptic plane going north',
              minimum=-360.0, maximum=360.0),
    ParamSpec('telescope.area_to_mass_m2_kg', 0.008,
              'telescope SRP: sun-facing area over mass (m²/kg); ~33 m² sunshield / 4100 kg',
              minimum=0.0, maximum=1.0),
    ParamSpec('telescope.srp_coefficient', 1.3,
              'telescope SRP: radiation pressure coefficient Cr (1 = absorbing, 2 = mirror)',
              minimum=0.0, maximum=2.0),
    ParamSpec('formation.distance_m', 38.8e6, 'nominal telescope-starshade distance along the LOS (m)',
              minimum=1.0e6, maximum=2.0e8),
    ParamSpec('formation.earth_angle_deg', 43.5,
              'angle between the LOS and the telescope->Earth direction at epoch (deg)',
              minimum=0.5, maximum=179.5),
    ParamSpec('formation.los_azimuth_mode', 'worst_case',
              "'worst_case': LOS azimuth about the telescope->Earth direction that maximises the "
              "lateral relative acceleration at epoch; 'fixed': use formation.los_azimuth_deg",
              choices=('worst_case', 'fixed')),
    ParamSpec('formation.los_azimuth_deg', 0.0,
              'LOS azimuth about the telescope->Earth direction (deg), 0 = towards the ecliptic '
              'north pole side, 90 = along Earth-direction × north; used in fixed mode',
              minimum=-360.0, maximum=360.0),
    ParamSpec('srp.hub_diameter_m', 10.0, 'starshade hub diameter (m)', minimum=0.0, maximum=100.0),
    ParamSpec('srp.petal_count', 24, 'number of starshade petals', minimum=0, maximum=100),
    ParamSpec('srp.petal_area_m2', 10.66, 'area of one petal (m²)', minimum=0.0, maximum=1000.0),
    ParamSpec('srp.absorptivity', 0.92, 'starshade optical absorptivity (fraction)', minimum=0.0, maximum=1.0),
    ParamSpec('srp.specular', 0.04, 'starshade specular reflectivity (fraction)', minimum=0.0, maximum=1.0),
    ParamSpec('srp.diffuse', 0.04, 'starshade diffuse reflectivity (fraction)', minimum=0.0, maximum=1.0),
    ParamSpec('srp.pressure_1au_n_m2', 4.56e-6,
              'solar radiation pressure at 1 au on an absorbing surface (N/m²), scaled by (1 au/r)²',
              minimum=0.0, maximum=1.0e-4),
    ParamSpec('attitude.spin_rate_deg_s', 2.0, 'starshade spin rate about its body +z axis (deg/s)',
              minimum=-30.0, maximum=30.0),
    ParamSpec('attitude.axis_offset_deg', 1.0, 'angle between the spin axis and the LOS (deg)',
              minimum=0.0, maximum=30.0),
    ParamSpec('attitude.precession_rate_deg_s', 4.0, 'precession rate of the spin axis about the LOS (deg/s)',
              minimum=-30.0, maximum=30.0),
    ParamSpec('attitude.spin_phase_deg', 0.0, 'spin angle at epoch (deg)', minimum=-360.0, maximum=360.0),
    ParamSpec('attitude.precession_phase_deg', 0.0, 'precession angle of the spin axis at epoch (deg)',
              minimum=-360.0, maximum=360.0),
    *THRUSTER_PARAMS,
    ParamSpec('thrusters.min_on_time_s', 0.005, 'true minimum on-time: shorter commands do not fire (s)',
              minimum=0.0, maximum=0.5),
    ParamSpec('thrusters.max_on_time_s', 0.95, 'longest accepted on-time; longer commands are rejected (s)',
              minimum=0.001, maximum=10.0),
    ParamSpec('thrusters.delay_s', 1.0, 'nominal command-to-thrust delay (s)', minimum=0.0, maximum=10.0),
    ParamSpec('thrusters.delay_3sigma_s', 0.05, 'per-burn command-to-thrust delay variation, 3σ (s)',
              minimum=0.0, maximum=0.5),
    ParamSpec('thrusters.magnitude_variation_3sigma', 0.01,
              'per-burn, per-thruster thrust magnitude variation, 3σ (fraction)', minimum=0.0, maximum=0.5),
    ParamSpec('thrusters.angle_variation_3sigma_deg', 0.1,
              'per-burn, per-thruster thrust direction variation, 3σ per tilt axis (deg)',
              minimum=0.0, maximum=10.0),
    ParamSpec('dispersion.initial_position_offset_m', [0.0, 0.0, 0.0],
              'per-run offset of the initial relative position from (0, 0, distance), frame F (m)',
              length=3, minimum=-1.0e7, maximum=1.0e7),
    ParamSpec('dispersion.initial_velocity_offset_mps', [0.0, 0.0, 0.0],
              'per-run initial relative velocity (nominal zero in F), frame F (m/s)',
              length=3, minimum=-100.0, maximum=100.0),
    ParamSpec('dispersion.propellant_mass_error_kg', 0.0,
              'per-run error of the on-board propellant knowledge: true = mass.propellant_kg + this (kg)',
              minimum=-1.0e5, maximum=1.0e5),
    ParamSpec('dispersion.thrust_magnitude_bias_known', [0.0] * N_THRUSTERS,
              'per-run thrust magnitude bias known on board, per thruster (fraction)',
              length=N_THRUSTERS, minimum=-0.5, maximum=0.5),
    ParamSpec('dispersion.thrust_magnitude_bias_unknown', [0.0] * N_THRUSTERS,
              'per-run thrust magnitude bias unknown on board, per thruster (fraction)',
              length=N_THRUSTERS, minimum=-0.5, maximum=0.5),
    ParamSpec('dispersion.thrust_angle_bias_known_rad', [0.0] * (2 * N_THRUSTERS),
              'per-run thrust direction bias known on board, 16 × (e1, e2) tilts of '
              'spacecraft.tilted_directions (rad)', length=2 * N_THRUSTERS, minimum=-0.5, maximum=0.5),
    ParamSpec('dispersion.thrust_angle_bias_unknown_rad', [0.0] * (2 * N_THRUSTERS),
              'per-run thrust direction bias unknown on board, 16 × (e1, e2) tilts (rad)',
              length=2 * N_THRUSTERS, minimum=-0.5, maximum=0.5),
    ParamSpec('dispersion.spin_phase_deg', 0.0,
              'per-run spin angle added to attitude.spin_phase_deg (deg): the phase of the prescribed '
              'worst-case attitude motion, which no one controls', minimum=0.0, maximum=360.0),
    ParamSpec('dispersion.precession_phase_deg', 0.0,
              'per-run precession angle added to attitude.precession_phase_deg (deg)',
              minimum=0.0, maximum=360.0),
)


@dataclass(frozen=True)
class EnvConfig:
    """Validated environment parameters in SI units (angles in rad, rates in rad/s)."""
    epoch_tdb_jd: float
    ephemeris_step_s: float
    orbit_ax_m: float
    orbit_az_m: float
    orbit_inplane_phase_rad: float
    orbit_outofplane_phase_rad: float
    telescope_area_to_mass_m2_kg: float
    telescope_srp_coefficient: float
    distance_m: float
    earth_angle_rad: float
    los_azimuth_mode: str
    los_azimuth_rad: float
    plate_area_m2: float
    absorptivity: float
    specular: float
    diffuse: float
    pressure_1au_n_m2: float
    spin_rate_rad_s: float
    axis_offset_rad: float
    precession_rate_rad_s: float
    spin_phase_rad: float
    precession_phase_rad: float
    layout: ThrusterLayout
    dry_mass_kg: float
    propellant_kg: float            # true initial propellant (known + dispersion error)
    min_on_time_s: float
    max_on_time_s: float
    delay_s: float
    delay_sigma_s: float
    magnitude_variation_sigma: float
    angle_variation_sigma_rad: float
    initial_position_m: tuple[float, float, float]      # F
    initial_velocity_mps: tuple[float, float, float]    # F
    true_force_n: tuple[float, ...]                     # (16,) force_n·(1 + known + unknown)
    true_directions: tuple[tuple[float, float, float], ...]  # (16, 3) B, tilted by known + unknown

    @classmethod
    def from_params(cls, p: dict[str, Any]) -> EnvConfig:
        """Build from a dict returned by `validate(PARAMS, raw)`; cross-field checks raise
        ParameterError naming the key."""
        optics = p['srp.absorptivity'] + p['srp.specular'] + p['srp.diffuse']
        if abs(optics - 1.0) > 1e-6:
            raise ParameterError('srp.absorptivity',
                                 f'absorptivity + specular + diffuse must be 1, got {optics:.6f}')
        if p['thrusters.min_on_time_s'] >= p['thrusters.max_on_time_s']:
            raise ParameterError('thrusters.min_on_time_s', 'must be below thrusters.max_on_time_s')
        propellant = p['mass.propellant_kg'] + p['dispersion.propellant_mass_error_kg']
        if propellant < 0.0:
            raise ParameterError('dispersion.propellant_mass_error_kg',
                                 f'true propellant mass would be negative ({propellant:.3f} kg)')
        layout = layout_from_params(p)
        bias = np.asarray(p['dispersion.thrust_magnitude_bias_known']) + np.asarray(
            p['dispersion.thrust_magnitude_bias_unknown'])
        tilts = np.asarray(p['dispersion.thrust_angle_bias_known_rad']) + np.asarray(
            p['dispersion.thrust_angle_bias_unknown_rad'])
        directions = tilted_directions(layout.directions, tilts.reshape(N_THRUSTERS, 2))
        plate = math.pi * (0.5 * p['srp.hub_diameter_m']) ** 2 + p['srp.petal_count'] * p['srp.petal_area_m2']
        rad = math.radians
        return cls(
            epoch_tdb_jd=p['epoch_tdb_jd'],
            ephemeris_step_s=p['ephemeris.step_s'],
            orbit_ax_m=p['orbit.ax_m'],
            orbit_az_m=p['orbit.az_m'],
            orbit_inplane_phase_rad=rad(p['orbit.inplane_phase_deg']),
            orbit_outofplane_phase_rad=rad(p['orbit.outofplane_phase_deg']),
            telescope_area_to_mass_m2_kg=p['telescope.area_to_mass_m2_kg'],
            telescope_srp_coefficient=p['telescope.srp_coefficient'],
            distance_m=p['formation.distance_m'],
            earth_angle_rad=rad(p['formation.earth_angle_deg']),
            los_azimuth_mode=p['formation.los_azimuth_mode'],
            los_azimuth_rad=rad(p['formation.los_azimuth_deg']),
            plate_area_m2=plate,
            absorptivity=p['srp.absorptivity'],
            specular=p['srp.specular'],
            diffuse=p['srp.diffuse'],
            pressure_1au_n_m2=p['srp.pressure_1au_n_m2'],
            spin_rate_rad_s=rad(p['attitude.spin_rate_deg_s']),
            axis_offset_rad=rad(p['attitude.axis_offset_deg']),
            precession_rate_rad_s=rad(p['attitude.precession_rate_deg_s']),
            spin_phase_rad=rad(p['attitude.spin_phase_deg'] + p['dispersion.spin_phase_deg']),
            precession_phase_rad=rad(p['attitude.precession_phase_deg'] + p['dispersion.precession_phase_deg']),
            layout=layout,
            dry_mass_kg=p['mass.dry_kg'],
            propellant_kg=propellant,
            min_on_time_s=p['thrusters.min_on_time_s'],
            max_on_time_s=p['thrusters.max_on_time_s'],
            delay_s=p['thrusters.delay_s'],
            delay_sigma_s=p['thrusters.delay_3sigma_s'] / 3.0,
            magnitude_variation_sigma=p['thrusters.magnitude_variation_3sigma'] / 3.0,
            angle_variation_sigma_rad=rad(p['thrusters.angle_variation_3sigma_deg']) / 3.0,
            initial_position_m=_triple(np.array([0.0, 0.0, p['formation.distance_m']])
                                       + np.asarray(p['dispersion.initial_position_offset_m'])),
            initial_velocity_mps=_triple(p['dispersion.initial_velocity_offset_mps']),
            true_force_n=tuple(float(f) for f in layout.force_n * (1.0 + bias)),
            true_directions=tuple(_triple(d) for d in directions),
        )


def _triple(v: Any) -> tuple[float, float, float]:
    """Three floats from a length-3 sequence (validated by the ParamSpec lengths)."""
    x, y, z = (float(c) for c in v)
    return x, y, z


def default_config(**overrides: Any) -> EnvConfig:
    """EnvConfig from the defaults with dotted-name overrides, e.g.
    `default_config(**{'orbit.ax_m': 0.0})` (tests, benchmarks)."""
    return EnvConfig.from_params(validate(PARAMS, overrides))
