"""The environment truth-model core: telescope orbit, starshade relative motion, attitude,
SRP, thruster execution and mass, stepped at 1 s.

Frames (see also `starshade_msgs_py.types`):
- ICRF: barycentric, DE421 axes, TDB seconds since `epoch_tdb_jd`.
- F (formation): origin at the telescope, inertially fixed for the run. With ê the unit
  telescope->Earth vector at the epoch and ĥ the Earth-Moon barycentre's orbit normal (ecliptic
  north), the LOS is ẑ = cos(θ)·ê + sin(θ)·(cos(α)·p̂ + sin(α)·q̂) with θ the Earth angle,
  p̂ = ĥ orthogonalised against ê, q̂ = ê × p̂ and α the LOS azimuth. x̂ is the component of ê
  perpendicular to the LOS (so Earth's tidal pull is mostly along +x), ŷ = ẑ × x̂.
- B (starshade body): +z_B the spin axis, nominally along −LOS (facing the telescope); see
  `attitude.py`. Quaternions (x, y, z, w) rotate B vectors into F.

Initial relative state: position (0, 0, distance) + dispersion offset; velocity zero in F (the
starshade starts with the telescope's inertial velocity) + dispersion offset.

Worst-case LOS azimuth: the α maximising the lateral (x, y) non-thrust relative acceleration at the
epoch for the nominal attitude (a 1° scan refined by a bounded scalar search).
"""
from __future__ import annotations

import math

import numpy as np
from scipy.optimize import minimize_scalar

from starshade_msgs_py.diagnostics import DiagMessage, rejection
from starshade_msgs_py.topics import GNC_THRUSTER, NODE_ENV
from starshade_msgs_py.types import (
    NS_PER_S,
    Attitude,
    Diagnostic,
    Level,
    RelativeAcceleration,
    RelativeState,
    TelescopeState,
    ThrusterCommand,
    Truth,
)

from .attitude import PrescribedAttitude
from .config import EnvConfig
from .ephemeris import AU_M, BODIES, EARTH, GM, SUN, shared_table
from .orbit import lissajous_initial_state, rotating_frame, shared_orbit
from .relative_dynamics import ROW_BODY, RelativeAccel, State, differential_gravity, pack_rows
from .srp import flat_plate_force
from .thrusters import Burn, ThrusterModel

CHUNK_S = 3600          # relative-dynamics tables and telescope propagation are built per hour


def formation_axes(earth_dir: np.ndarray, north: np.ndarray, earth_angle_rad: float,
                   azimuth_rad: float) -> np.ndarray:
    """Rows x̂, ŷ, ẑ of F in ICRF for the LOS at `earth_angle_rad` from `earth_dir` and azimuth
    `azimuth_rad` about it, measured from `north` orthogonalised against `earth_dir`."""
    e = earth_dir / np.linalg.norm(earth_dir)
    p = north - (north @ e) * e
    p /= np.linalg.norm(p)
    q = np.cross(e, p)
    z = math.cos(earth_angle_rad) * e + math.sin(earth_angle_rad) * (math.cos(azimuth_rad) * p +
                                                                     math.sin(azimuth_rad) * q)
    x = e - (e @ z) * z
    x /= np.linalg.norm(x)
    return np.array([x, np.cross(z, x), z])


class Environment:
    """Truth model of the formation, advanced one 1 s tick per `step`.

    Deterministic: the same config and the same Generator state give a bit-identical run.
    """

    def __init__(self, config: EnvConfig, rng: np.random.Generator):
        self.config = config
        self._rng = rng
        cfg = config
        # The ephemeris table and the telescope orbit depend on the scenario, not on the run's
        # dispersions: the process's shared ones (a Monte Carlo worker builds them once).
        self._table = shared_table(cfg.epoch_tdb_jd, cfg.ephemeris_step_s)
        r0, v0 = lissajous_initial_state(cfg.epoch_tdb_jd, cfg.orbit_ax_m, cfg.orbit_az_m,
                                         cfg.orbit_inplane_phase_rad, cfg.orbit_outofplane_phase_rad)
        self._orbit = shared_orbit(cfg.epoch_tdb_jd, cfg.ephemeris_step_s, r0, v0, cfg.telescope_area_to_mass_m2_kg,
                                   cfg.telescope_srp_coefficient, cfg.pressure_1au_n_m2, chunk_s=CHUNK_S)
        self._attitude = PrescribedAttitude(cfg.spin_rate_rad_s, cfg.axis_offset_rad, cfg.precession_rate_rad_s,
                                            cfg.spin_phase_rad, cfg.precession_phase_rad)
        self._thrusters = ThrusterModel(cfg)
        self._accel = RelativeAccel(len(BODIES), SUN, cfg.specular, cfg.diffuse)
        self._mass = cfg.dry_mass_kg + cfg.propellant_kg
        self._propellant_used = 0.0
        self._plate_k = cfg.pressure_1au_n_m2 * AU_M ** 2 * cfg.plate_area_m2
        self._state = (*cfg.initial_position_m, *cfg.initial_velocity_mps)
        self._k = 0
        self._burns: list[Burn] = []
        self._rejected = 0
        self._a_now: tuple[float, float, float] | None = None
        self._chunk = -1
        self._rows: np.ndarray = np.zeros((0, 0))     # the grid rows of the loaded chunk
        self._tel: np.ndarray = np.zeros((0, 6))      # the telescope states of the loaded chunk
        # (chunk, row index, row as floats) of the last row converted: the row ending one step
        # starts the next, and the truth and the step of a tick share their first row
        self._last_row: tuple[int, int, list[float]] = (-1, -1, [])

        bodies0 = self._table.positions(0.0)
        tel0 = np.concatenate([r0, v0])
        self._earth_dir0 = bodies0[EARTH] - r0
        self._north = rotating_frame(cfg.epoch_tdb_jd)[0][2]
        if cfg.los_azimuth_mode == 'worst_case':
            self.los_azimuth_rad = self._worst_case_azimuth(tel0, bodies0)
        else:
            self.los_azimuth_rad = cfg.los_azimuth_rad
        self._frame = formation_axes(self._earth_dir0, self._north, cfg.earth_angle_rad, self.los_azimuth_rad)

    # ------------------------------------------------------------------ public properties

    @property
    def t_ns(self) -> int:
        """Sim time (ns since the epoch) of the current tick."""
        return self._k * NS_PER_S

    @property
    def epoch_tdb_jd(self) -> float:
        """TDB Julian date of sim time 0."""
        return self.config.epoch_tdb_jd

    @property
    def formation_frame_icrf(self) -> np.ndarray:
        """(3, 3): rows are F's x, y, z axes as ICRF unit vectors."""
        return self._frame.copy()

    @property
    def attitude_model(self) -> PrescribedAttitude:
        """The prescribed attitude (closed form in sim time, s)."""
        return self._attitude

    @property
    def mass_kg(self) -> float:
        """True starshade mass (dry + remaining propellant), kg."""
        return self._mass

    @property
    def propellant_used_kg(self) -> float:
        """Propellant burned so far (kg)."""
        return self._propellant_used

    @property
    def propellant_remaining_kg(self) -> float:
        """Propellant left in the tank (kg)."""
        return self.config.propellant_kg - self._propellant_used

    # ------------------------------------------------------------------ tables

    def _load_chunk(self, c: int) -> None:
        """Tabulate the 0.5 s grid rows and telescope states of chunk c (ticks c·CHUNK_S ..)."""
        t = c * CHUNK_S + 0.5 * np.arange(2 * CHUNK_S + 1)
        tel = self._orbit.states(t)
        bodies = self._table.positions(t)
        d_icrf = tel[:, None, :3] - bodies
        d_f = d_icrf @ self._frame.T
        tel_srp = self._orbit.srp_acceleration(bodies[:, SUN] - tel[:, :3]) @ self._frame.T
        normals = self._attitude.spin_axes(t)
        self._rows = pack_rows(d_f, GM, tel_srp, normals)
        self._tel = tel[::2]
        self._chunk = c

    def _row_block(self, k: int, n: int) -> list[list[float]]:
        c = k // CHUNK_S
        if c != self._chunk:
            self._load_chunk(c)
        j = 2 * (k - c * CHUNK_S)
        chunk, row, floats = self._last_row
        if chunk == c and row == j:
            block: list[list[float]] = [floats, *self._rows[j + 1:j + n].tolist()]
        else:
            block = self._rows[j:j + n].tolist()
        self._last_row = (c, j + n - 1, block[-1])
        return block

    def _current_accel(self) -> tuple[float, float, float]:
        if self._a_now is None:
            x, y, z = self._state[:3]
            self._a_now = self._accel(self._row_block(self._k, 1)[0], x, y, z, self._plate_k / self._mass)
        a_now: tuple[float, float, float] = self._a_now
        return a_now

    # ------------------------------------------------------------------ geometry

    def _worst_case_azimuth(self, tel0: np.ndarray, bodies0: np.ndarray) -> float:
        cfg = self.config
        d_icrf = tel0[:3] - bodies0
        sun_icrf = bodies0[SUN] - tel0[:3]
        a_tel = self._orbit.srp_acceleration(sun_icrf[None])[0]
        area_mass = cfg.plate_area_m2 / (cfg.dry_mass_kg + cfg.propellant_kg)

        def lateral(alpha: float) -> float:
            axes = formation_axes(self._earth_dir0, self._north, cfg.earth_angle_rad, alpha)
            rho = np.array([0.0, 0.0, cfg.distance_m])
            acc = differential_gravity(d_icrf @ axes.T, rho, GM).sum(axis=0)
            acc += area_mass * flat_plate_force(axes @ sun_icrf - rho, [0.0, 0.0, -1.0], 1.0, cfg.specular,
                                                cfg.diffuse, cfg.pressure_1au_n_m2) - axes @ a_tel
            return math.hypot(acc[0], acc[1])

        grid = np.radians(np.arange(0.0, 360.0, 1.0))
        best = grid[int(np.argmax([lateral(a) for a in grid]))]
        res = minimize_scalar(lambda a: -lateral(a), bounds=(best - math.radians(1.0), best + math.radians(1.0)),
                              method='bounded', options={'xatol': 1e-8})
        return float(res.x) % (2.0 * math.pi)

    # ------------------------------------------------------------------ truth

    def truth(self) -> Truth:
        """Truth at the current tick."""
        stamp = self.t_ns
        k = self._k
        c = k // CHUNK_S
        if c != self._chunk:
            self._load_chunk(c)
        tel = self._tel[k - c * CHUNK_S].copy()
        state = np.array(self._state)
        t = float(k)
        # one new array per state, its halves handed out as views: the tables and the
        # integrator's floats stay private
        return Truth(
            stamp_ns=stamp,
            telescope=TelescopeState(stamp, tel[:3], tel[3:]),
            relative=RelativeState(stamp, state[:3], state[3:]),
            relative_accel=RelativeAcceleration(stamp, np.array(self._current_accel())),
            attitude=Attitude(stamp, self._attitude.quaternion(t), self._attitude.body_rate(t)),
            mass_kg=self._mass,
        )

    def acceleration_breakdown(self) -> dict[str, np.ndarray]:
        """Non-thrust relative acceleration at the current tick split by source (m/s², F):
        one entry per body of `ephemeris.BODIES`, 'srp_starshade', 'srp_telescope' (already
        negated: the telescope's SRP enters the relative acceleration with a minus sign), 'total'."""
        row = np.array(self._row_block(self._k, 1)[0])
        nb = len(BODIES)
        body = row[:nb * ROW_BODY].reshape(nb, ROW_BODY)
        rho = np.array(self._state[:3])
        grav = differential_gravity(body[:, :3], rho, GM)
        out = {name: grav[i] for i, name in enumerate(BODIES)}
        n = nb * ROW_BODY
        cfg = self.config
        out['srp_starshade'] = flat_plate_force(-(body[SUN, :3] + rho), row[n + 3:n + 6], cfg.plate_area_m2,
                                                cfg.specular, cfg.diffuse, cfg.pressure_1au_n_m2) / self._mass
        out['srp_telescope'] = -row[n:n + 3]
        out['total'] = sum(out.values())
        return out

    # ------------------------------------------------------------------ stepping

    def _reject(self, reason: str) -> Diagnostic:
        self._rejected += 1
        return Diagnostic(self.t_ns, Level.ERROR, NODE_ENV, rejection(GNC_THRUSTER.name, reason),
                          {'topic': GNC_THRUSTER.name, 'reason': reason, 'rejected_total': str(self._rejected)})

    def check_command(self, command: ThrusterCommand) -> Diagnostic | None:
        """The rejection of a command `step` would refuse (counted), or None if it is valid: 16
        finite on-times in [0, thrusters.max_on_time_s], stamped with the current tick."""
        reason = self._thrusters.check(command.on_times)
        if reason is None and command.stamp_ns != self.t_ns:
            reason = f'stamp {command.stamp_ns} ns is not the current tick {self.t_ns} ns'
        return None if reason is None else self._reject(reason)

    def step(self, command: ThrusterCommand | None) -> list[Diagnostic]:
        """Accept the thruster command issued at the current tick (None = none), then advance
        the state by 1 s.

        A command is rejected (ERROR diagnostic, nothing fires) unless it has 16 finite on-times
        in [0, thrusters.max_on_time_s] and is stamped with the current tick. An accepted burn
        starts one delay (with its per-burn variation) after the current tick. Returns the
        diagnostics of this step, stamped with the current (pre-step) tick: rejections and one
        'burn executed' per burn that finished inside the step."""
        diags: list[Diagnostic] = []
        k = self._k
        t0, t1 = float(k), float(k + 1)
        if command is not None:
            rejection = self.check_command(command)
            if rejection is not None:
                diags.append(rejection)
            elif command.is_burn:
                burn = self._thrusters.schedule(t0, command.on_times, self._rng)
                if burn is not None:
                    self._burns.append(burn)

        a1 = self._current_accel()
        rows = self._row_block(k, 3)
        state = self._accel.rk4(rows, self._state, self._plate_k / self._mass, a1)

        active = [b for b in self._burns if b.start_s < t1]
        if active:
            state, diags_burn = self._fire(active, state, t0, t1)
            diags.extend(diags_burn)
        self._state = state
        self._k = k + 1
        self._a_now = None
        return diags

    def _fire(self, active: list[Burn], state: State, t0: float, t1: float) -> tuple[State, list[Diagnostic]]:
        diags = []
        remaining = self.propellant_remaining_kg
        for b in [b for b in active if b.start_s >= t0 and b.propellant_kg == 0.0]:
            if b.total_propellant_kg > remaining:
                self._burns.remove(b)
                active.remove(b)
                diags.append(Diagnostic(self.t_ns, Level.ERROR, NODE_ENV, 'propellant exhausted: burn not executed',
                                        {'start_s': repr(b.start_s), 'needed_kg': repr(b.total_propellant_kg),
                                         'remaining_kg': repr(remaining)}))
            else:
                remaining -= b.total_propellant_kg
        if not active:
            return state, diags
        dv, dr, used = ThrusterModel.integrate(active, t0, t1, self._attitude, self._mass)
        used = float(used)
        self._mass -= used
        self._propellant_used += used
        x, y, z, vx, vy, vz = state
        # plain floats: numpy scalars in the state would make every later RK4 step ~4× slower
        (dx, dy, dz), (dvx, dvy, dvz) = dr.tolist(), dv.tolist()
        state = (x + dx, y + dy, z + dz, vx + dvx, vy + dvy, vz + dvz)
        for b in active:
            if b.end_s <= t1:
                self._burns.remove(b)
                diags.append(Diagnostic(self.t_ns, Level.OK, NODE_ENV, DiagMessage.BURN_EXECUTED, {
                    'start_s': repr(b.start_s),
                    'delta_v_x_mps': repr(float(b.delta_v[0])),
                    'delta_v_y_mps': repr(float(b.delta_v[1])),
                    'delta_v_z_mps': repr(float(b.delta_v[2])),
                    'propellant_kg': repr(float(b.propellant_kg)),
                }))
        return state, diags
