"""Optimised occulters.

The shipped profiles are the current design's (input hash), satisfy their constraints, and keep
the shadow ≤ 1e-10 over the 2.2 m disk in band — checked with the direct two-dimensional Fresnel
integral (independent of the Hankel route the design used) at points between the design's
constraint points; the linear program itself on a small problem.
"""
import dataclasses

import numpy as np
import pytest

from starshade_sensing.lowfs import occulter
from starshade_sensing.lowfs.bands import BANDS

NAMES = ('blue', 'green', 'red')


@pytest.mark.parametrize('band', NAMES)
def test_shipped_profile_is_the_current_design(band):
    """The stored key is the hash of today's inputs, the digest that of the stored values."""
    record = occulter.shipped_record(band)
    spec = occulter.DesignSpec.for_band(BANDS[band])
    assert record['key'] == spec.key()                 # same inputs as the script would use
    profile = occulter.load_profile(band)
    assert record['digest'] == profile.digest()        # the values are the ones written
    assert record['meets_bound'] is True
    assert profile.tip_radius_m == pytest.approx(BANDS[band].radius_m, rel=1e-12)
    # the bisection bracket is tight: the largest inner disk is known to 1.5 node steps
    assert 0.0 < record['infeasible_inner_radius_m'] - profile.inner_radius_m < 1.5 * spec.node_step_m


@pytest.mark.parametrize('band', NAMES)
def test_profile_constraints(band):
    """Monotone, tip width, gap, inner disk and outside the tip."""
    spec = occulter.DesignSpec.for_band(BANDS[band])
    p = occulter.load_profile(band)
    r = p.nodes_m
    assert np.all(np.diff(p.values) <= 1e-12)          # non-increasing (HiGHS feasibility tolerance)
    petal = p.values * 2.0 * np.pi * r / spec.n_petals
    gap = (1.0 - p.values) * 2.0 * np.pi * r / spec.n_petals
    assert petal.min() >= spec.tip_width_m * (1 - 1e-9)
    assert gap.min() >= spec.min_gap_m * (1 - 1e-9)
    assert p(np.array([0.0, 0.5 * p.inner_radius_m]))[0] == 1.0
    assert p(np.array([p.tip_radius_m + 0.01]))[0] == 0.0


@pytest.mark.parametrize('band', NAMES)
def test_in_band_shadow_below_1e_10_by_the_direct_integral(band):
    """Off the design grid in ρ and λ, by the independent route."""
    spec = occulter.DesignSpec.for_band(BANDS[band])
    p = occulter.load_profile(band)
    lam_step = (spec.band_max_m - spec.band_min_m) / (spec.n_wavelengths - 1)
    lams = spec.design_wavelengths_m()[[0, 9, 20, 31, 39]] + 0.5 * lam_step
    rho = np.linspace(0.0, spec.shadow_radius_m, 12) + 0.013
    rho = rho[rho <= spec.shadow_radius_m]
    worst = occulter.max_intensity(p, np.append(lams, spec.band_max_m), rho, spec.distance_m, direct=True)
    assert worst <= spec.max_intensity
    assert worst > 1e-3 * spec.max_intensity            # not vacuous: the design uses its budget


def test_hankel_and_direct_routes_agree():
    """Out of band (field ~1e-2) and in band (~1e-5).

    The two quadratures agree to < 1e-9 absolute, i.e. 1e-4 of the in-band field that the 1e-10
    bound is about.
    """
    b = BANDS['green']
    p = occulter.load_profile('green')
    rho = np.array([0.0, 0.37, 1.1, 2.2, 3.5])
    for lam in (650e-9, 800e-9, 1.1e-6):
        u_h = p.field(rho, lam, b.distance_m)
        u_d = occulter.direct_field(p, rho, lam, b.distance_m)
        assert np.abs(u_h - u_d).max() < 1e-9


def test_opaque_disk_closed_form():
    """Both routes reproduce the opaque disk's closed form.

    On the axis behind an opaque disk of radius a the Fresnel field is exactly exp(iπa²/(λz))
    (the Arago spot at full brightness).
    """
    lam, z, a = 700e-9, 30e6, 5.0
    disk = occulter.Profile(a, a + 1e-9, np.array([1.0, 1.0]))      # opaque out to a + 1 nm
    a_eff = a + 1e-9
    expected = np.exp(1j * np.pi * a_eff * a_eff / (lam * z))
    assert abs(disk.field(np.array([0.0]), lam, z)[0] - expected) < 1e-9
    assert abs(occulter.direct_field(disk, np.array([0.0]), lam, z)[0] - expected) < 1e-9


def test_linear_program_on_a_small_problem():
    """A coarse design (5 wavelengths, 0.55 m constraint spacing, 5 cm nodes).

    The solution meets its bound at its constraint points by the direct route, and a too-large
    inner disk is reported infeasible rather than returned.
    """
    base = occulter.DesignSpec.for_band(BANDS['red'])
    spec = dataclasses.replace(base, n_wavelengths=5, rho_step_m=0.55, node_step_m=0.05, max_intensity=1e-8)
    p = occulter.solve_at(spec, 0.4 * spec.tip_radius_m)
    assert p is not None
    worst = occulter.max_intensity(p, spec.design_wavelengths_m(), spec.constraint_rho_m(), spec.distance_m,
                                   direct=True)
    assert worst <= spec.max_intensity * 1.001          # HiGHS primal feasibility tolerance 1e-7 on ~1e-4
    assert occulter.solve_at(spec, 0.95 * spec.tip_radius_m) is None


def test_stale_profiles_are_refused(monkeypatch):
    """A changed formulation invalidates the shipped file."""
    monkeypatch.setattr(occulter, 'FORMAT_VERSION', occulter.FORMAT_VERSION + 1)
    with pytest.raises(ValueError, match='stale'):
        occulter.load_profile('blue')
