"""The scenario epoch (a TDB Julian date, as the ephemeris uses it) as a civil UTC date.

TDB → UTC with ERFA (pyerfa), in the three steps of the time scales:
TDB − TT is a periodic term of at most ~1.7 ms (ERFA's `dtdb`, the Fairhead & Bretagnon series,
evaluated at the geocentre), TT − TAI = 32.184 s exactly, and TAI − UTC is the leap-second count
(37 s since 2017-01-01; ERFA's table). So a TDB epoch is about 69.18 s ahead of the UTC clock
reading of the same instant.
"""
from __future__ import annotations

import erfa

from .stamps import NS_PER_S

_UNIX_EPOCH_UTC_JD = 2440587.5     # 1970-01-01T00:00:00 UTC
_SECONDS_PER_DAY = 86400


def tdb_jd_to_utc(tdb_jd: float) -> tuple[str, int]:
    """The UTC date of a TDB Julian date.

    Parameters
    ----------
    tdb_jd : float
        Julian date in TDB (days).

    Returns
    -------
    iso : str
        ISO 8601 UTC, millisecond resolution, e.g. '2026-12-31T23:58:50.816Z'.
    unix_ns : int
        Nanoseconds since 1970-01-01T00:00:00 UTC (the ROS time of that instant; UNIX time
        ignores leap seconds, as ROS time does).
    """
    tdb1, tdb2 = float(tdb_jd), 0.0
    dtr = erfa.dtdb(tdb1, tdb2, 0.0, 0.0, 0.0, 0.0)
    tt1, tt2 = erfa.tdbtt(tdb1, tdb2, dtr)
    tai1, tai2 = erfa.tttai(tt1, tt2)
    utc1, utc2 = erfa.taiutc(tai1, tai2)
    year, month, day, hmsf = erfa.d2dtf('UTC', 3, utc1, utc2)
    h, m, s, frac = (int(x) for x in hmsf.tolist())
    iso = f'{int(year):04d}-{int(month):02d}-{int(day):02d}T{h:02d}:{m:02d}:{s:02d}.{frac:03d}Z'
    # The UTC date as a day count plus the clock reading (no leap second falls on an epoch).
    days = erfa.cal2jd(int(year), int(month), int(day))
    day_jd = days[0] + days[1]
    whole_s = round((day_jd - _UNIX_EPOCH_UTC_JD) * _SECONDS_PER_DAY) + h * 3600 + m * 60 + s
    _, _, _, fine = erfa.d2dtf('UTC', 9, utc1, utc2)
    return iso, whole_s * NS_PER_S + int(fine.tolist()[3])
