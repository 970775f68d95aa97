"""TDB → UTC of the scenario epoch, against the time-scale facts: TT − TAI = 32.184 s, TAI − UTC =
37 s from 2017-01-01 (36 s in the second half of 2016), |TDB − TT| ≤ 1.7 ms."""
from datetime import UTC, datetime

import pytest

from starshade_msgs_py.epoch import tdb_jd_to_utc


def _unix_s(iso: str) -> float:
    return datetime.strptime(iso, '%Y-%m-%dT%H:%M:%S.%f').replace(tzinfo=UTC).timestamp()


@pytest.mark.parametrize(('tdb_jd', 'tdb_civil', 'tai_minus_utc'), [
    (2461406.5, '2027-01-01T00:00:00.000', 37.0),     # the default scenario epoch
    (2457570.5, '2016-07-01T00:00:00.000', 36.0),     # before the 2016-12-31 leap second
])
def test_tdb_epoch_to_utc(tdb_jd, tdb_civil, tai_minus_utc):
    iso, unix_ns = tdb_jd_to_utc(tdb_jd)
    assert iso.endswith('Z')
    offset = _unix_s(tdb_civil) - unix_ns / 1e9          # TDB clock reading − UTC clock reading
    assert offset == pytest.approx(32.184 + tai_minus_utc, abs=1.7e-3)
    assert _unix_s(iso[:-1]) == pytest.approx(unix_ns / 1e9, abs=1e-3)


def test_default_epoch_date():
    assert tdb_jd_to_utc(2461406.5)[0] == '2026-12-31T23:58:50.816Z'
