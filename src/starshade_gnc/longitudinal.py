"""Longitudinal "rate damping" (docs/design.md section 6, seed 000): the ±250 km longitudinal requirement is
loose, so the longitudinal axis gets a Δv only together with a lateral burn (no extra science
interruption), only when the longitudinal relative speed exceeds a deadzone, opposing that speed,
and never larger than a fraction of the lateral Δv of the same burn.
"""
from __future__ import annotations

import math


def rate_damping_dv(v_z_mps: float, lateral_dv_mps: float, deadzone_mps: float, cap_fraction: float) -> float:
    """Longitudinal Δv (m/s, along F +z) to add to a lateral burn.

    v_z_mps: estimated longitudinal relative velocity at thrust time (m/s, F z).
    lateral_dv_mps: magnitude of the same burn's lateral Δv (m/s); 0 means no lateral burn, hence
    no longitudinal burn either.
    Returns −sign(v_z)·min(|v_z|, cap_fraction·lateral_dv) when |v_z| > deadzone, else 0: the
    damping aims at zero speed and is normally limited by the cap.
    """
    if lateral_dv_mps <= 0.0 or not abs(v_z_mps) > deadzone_mps:
        return 0.0
    return -math.copysign(min(abs(v_z_mps), cap_fraction * lateral_dv_mps), v_z_mps)
