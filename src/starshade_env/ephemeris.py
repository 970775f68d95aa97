"""DE421 solar-system ephemeris, tabulated on a fixed grid and interpolated.

Bodies (index order of `BODIES`): Sun, Earth, Moon, Mercury, Venus, Mars barycentre, Jupiter,
Saturn, Uranus, Neptune, Pluto barycentres. Positions are barycentric ICRF (m), velocities m/s,
times in TDB seconds since the epoch.

Interpolation: cubic Hermite on positions and velocities at the grid nodes (default 360 s, the
seeds' SPICE step). Its truncation error h⁴/384·|x⁽⁴⁾| is ~1e-6 m for the Moon's geocentric
motion (the fastest curvature among the bodies). jplephem itself resolves time only to ~6e-7 s
(it adds the day offset to a ~46000-day count in float64), a jitter of ~2 cm for a 30 km/s
planet in the nodes and in any direct evaluation alike; either way the differential acceleration
on the starshade changes by < 1e-15 m/s² (tested against direct jplephem). jplephem is only
called to build the table, never in the integrators' inner loops; the table extends itself
when asked for a later time.
"""
from __future__ import annotations

from functools import lru_cache

import de421
import numpy as np
from jplephem import Ephemeris

BODIES = ('sun', 'earth', 'moon', 'mercury', 'venus', 'mars', 'jupiter', 'saturn', 'uranus',
          'neptune', 'pluto')
SUN, EARTH, MOON = 0, 1, 2
SECONDS_PER_DAY = 86400.0

_EPH = Ephemeris(de421)
AU_M = float(_EPH.AU) * 1e3
_GM_UNIT = AU_M ** 3 / SECONDS_PER_DAY ** 2          # au³/day² -> m³/s²
GM_EARTH_MOON = float(_EPH.GMB) * _GM_UNIT
GM = np.array([
    float(_EPH.GMS),
    float(_EPH.GMB) * _EPH.moon_share,               # Earth: EMRAT/(1+EMRAT) of the Earth-Moon GM
    float(_EPH.GMB) * _EPH.earth_share,
    float(_EPH.GM1), float(_EPH.GM2), float(_EPH.GM4), float(_EPH.GM5), float(_EPH.GM6),
    float(_EPH.GM7), float(_EPH.GM8), float(_EPH.GM9),
]) * _GM_UNIT
GM_SUN = float(GM[SUN])


def direct_states(epoch_tdb_jd: float, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Barycentric positions (m) and velocities (m/s) of BODIES straight from jplephem,
    shape (len(t), n_bodies, 3). Time passed as (epoch, offset) to keep full precision."""
    t = np.atleast_1d(np.asarray(t_s, dtype=float))
    days = t / SECONDS_PER_DAY

    def pv(name: str) -> tuple[np.ndarray, np.ndarray]:
        p, v = _EPH.position_and_velocity(name, epoch_tdb_jd, days)
        position: np.ndarray = p.T * 1e3
        velocity: np.ndarray = v.T * (1e3 / SECONDS_PER_DAY)
        return position, velocity

    emb_p, emb_v = pv('earthmoon')
    moon_p, moon_v = pv('moon')      # geocentric
    earth_p = emb_p - _EPH.earth_share * moon_p
    earth_v = emb_v - _EPH.earth_share * moon_v
    pos, vel = {'earth': earth_p, 'moon': earth_p + moon_p}, {'earth': earth_v, 'moon': earth_v + moon_v}
    for name in BODIES:
        if name not in pos:
            pos[name], vel[name] = pv(name)
    return (np.stack([pos[n] for n in BODIES], axis=1), np.stack([vel[n] for n in BODIES], axis=1))


def earth_moon_barycentre_state(epoch_tdb_jd: float, t_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Barycentric position (m) and velocity (m/s) of the Earth-Moon barycentre."""
    p, v = _EPH.position_and_velocity('earthmoon', epoch_tdb_jd, np.array([t_s / SECONDS_PER_DAY]))
    return p[:, 0] * 1e3, v[:, 0] * (1e3 / SECONDS_PER_DAY)


class EphemerisTable:
    """Body states on a grid t = k·step (k ≥ 0, s after the epoch), cubic-Hermite interpolated."""

    def __init__(self, epoch_tdb_jd: float, step_s: float = 360.0, span_s: float = 7200.0):
        self.epoch_tdb_jd = float(epoch_tdb_jd)
        self.step_s = float(step_s)
        self._pos = np.empty((0, len(BODIES), 3))
        self._vel = np.empty((0, len(BODIES), 3))
        self._extend(span_s)

    @property
    def end_s(self) -> float:
        """Last time covered by the table (s after the epoch)."""
        return (len(self._pos) - 1) * self.step_s

    def _extend(self, until_s: float) -> None:
        k_end = int(np.ceil(until_s / self.step_s)) + 1
        k_start = len(self._pos)
        if k_end < k_start:
            return
        p, v = direct_states(self.epoch_tdb_jd, np.arange(k_start, k_end + 1) * self.step_s)
        self._pos = np.concatenate([self._pos, p])
        self._vel = np.concatenate([self._vel, v])

    def positions(self, t_s: float | np.ndarray) -> np.ndarray:
        """Interpolated barycentric positions (m), shape (len(t), n_bodies, 3) (or
        (n_bodies, 3) for a scalar t)."""
        scalar = np.ndim(t_s) == 0
        t = np.atleast_1d(np.asarray(t_s, dtype=float))
        if t.max() >= self.end_s:
            # grow geometrically so that a long run extends the table only a few times
            self._extend(max(t.max(), 2.0 * self.end_s) + self.step_s)
        if t.min() < 0.0:
            raise ValueError(f'the ephemeris table starts at the epoch, asked for {t.min()} s')
        h = self.step_s
        k = np.floor(t / h).astype(int)
        s = (t - k * h) / h
        s2, s3 = s * s, s * s * s
        h00 = (2 * s3 - 3 * s2 + 1)[:, None, None]
        h10 = ((s3 - 2 * s2 + s) * h)[:, None, None]
        h01 = (-2 * s3 + 3 * s2)[:, None, None]
        h11 = ((s3 - s2) * h)[:, None, None]
        out: np.ndarray = h00 * self._pos[k] + h10 * self._vel[k] + h01 * self._pos[k + 1] + h11 * self._vel[k + 1]
        return out[0] if scalar else out


@lru_cache(maxsize=8)
def shared_table(epoch_tdb_jd: float, step_s: float = 360.0) -> EphemerisTable:
    """The table of (`epoch_tdb_jd`, `step_s`) for the whole process, shared by every environment built
    with them, so that a Monte Carlo worker evaluates each node once for all its runs.

    Sharing cannot change a run: a node's value is jplephem's at its time whichever run first
    asked for it and however the table grew (tested), and a table is only ever appended to.
    """
    return EphemerisTable(epoch_tdb_jd, step_s)
