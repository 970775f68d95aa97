"""Prescribed starshade attitude (closed form): a spinning, coning body.

Frames: F as in `starshade_msgs_py.types`; body B with +z_B the spin axis, nominally along −LOS
(the plate normal faces the telescope), x_B/y_B in the hub plane. The motion is that of a torque-
free axisymmetric body: the spin axis s = R ẑ_B is tilted by β (`axis_offset`) from the cone axis
L = −ẑ_F and precesses about L at Ω_p (`precession_rate`, right-handed about L); the component of
the angular velocity along s is ω_s (`spin_rate`). For the seeds' inertias (42390 about the spin
axis, 21289 transverse) torque-free coning gives Ω_p = (I_s/I_t)·ω_s/cos β ≈ 3.98°/s for
ω_s = 2°/s, the seeds' "~4°/s".

    R_FB(t) = Rx(π) · Rz(ψ) · Ry(β) · Rz(φ),   ψ = ψ0 + Ω_p t,   φ = φ0 + (ω_s − Ω_p cos β) t

Rx(π) turns the cone-axis frame (z = L) into F. The body rate in B is
(−Ω_p sin β cos φ, Ω_p sin β sin φ, ω_s). The environment samples this closed form at its 0.5 s
attitude steps (the RK4 stage times of the 1 s position step) and at burn quadrature nodes.
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np


class PrescribedAttitude:
    """Attitude of B with respect to F as a function of sim time t (s)."""

    def __init__(self, spin_rate_rad_s: float, axis_offset_rad: float, precession_rate_rad_s: float,
                 spin_phase_rad: float = 0.0, precession_phase_rad: float = 0.0):
        self.spin_rate = float(spin_rate_rad_s)
        self.beta = float(axis_offset_rad)
        self.precession_rate = float(precession_rate_rad_s)
        self.spin_phase = float(spin_phase_rad)
        self.precession_phase = float(precession_phase_rad)
        self.relative_spin_rate = self.spin_rate - self.precession_rate * math.cos(self.beta)

    def angles(self, t_s: float | np.ndarray) -> tuple[Any, Any]:
        """(ψ, φ) precession and body-relative spin angles (rad) at t."""
        return (self.precession_phase + self.precession_rate * t_s,
                self.spin_phase + self.relative_spin_rate * t_s)

    def matrices(self, t_s: float | np.ndarray) -> np.ndarray:
        """R_FB (rotates B vectors into F) at times t: shape (len(t), 3, 3), or (3, 3) for scalar t."""
        scalar = np.ndim(t_s) == 0
        psi, phi = self.angles(np.atleast_1d(np.asarray(t_s, dtype=float)))
        cp, sp, cf, sf = np.cos(psi), np.sin(psi), np.cos(phi), np.sin(phi)
        cb, sb = math.cos(self.beta), math.sin(self.beta)
        # Rz(ψ)·Ry(β)·Rz(φ), then Rx(π) negates rows y and z
        r = np.empty((len(psi), 3, 3))
        r[:, 0, 0] = cp * cb * cf - sp * sf
        r[:, 0, 1] = -cp * cb * sf - sp * cf
        r[:, 0, 2] = cp * sb
        r[:, 1, 0] = -(sp * cb * cf + cp * sf)
        r[:, 1, 1] = -(-sp * cb * sf + cp * cf)
        r[:, 1, 2] = -(sp * sb)
        r[:, 2, 0] = sb * cf
        r[:, 2, 1] = -sb * sf
        r[:, 2, 2] = -cb
        return r[0] if scalar else r

    def spin_axes(self, t_s: float | np.ndarray) -> np.ndarray:
        """Body +z axis (the plate normal) in F at times t, shape (len(t), 3)."""
        psi, _ = self.angles(np.atleast_1d(np.asarray(t_s, dtype=float)))
        sb, cb = math.sin(self.beta), math.cos(self.beta)
        return np.stack([sb * np.cos(psi), -sb * np.sin(psi), np.full_like(psi, -cb)], axis=1)

    def quaternion(self, t_s: float) -> np.ndarray:
        """(x, y, z, w) quaternion rotating B vectors into F at time t (w ≥ 0)."""
        psi, phi = self.angles(float(t_s))
        # qz(ψ) ⊗ qy(β) ⊗ qz(φ) = (sin(β/2)·(−sin h), sin(β/2)·cos h, cos(β/2)·sin g, cos(β/2)·cos g)
        # with g = (ψ+φ)/2, h = (ψ−φ)/2; then qx(π) ⊗ (x, y, z, w) = (w, −z, y, −x)
        g, h = 0.5 * (psi + phi), 0.5 * (psi - phi)
        cb2, sb2 = math.cos(0.5 * self.beta), math.sin(0.5 * self.beta)
        x, y, z, w = -sb2 * math.sin(h), sb2 * math.cos(h), cb2 * math.sin(g), cb2 * math.cos(g)
        q = np.array([w, -z, y, -x])
        return q if q[3] >= 0.0 else -q

    def body_rate(self, t_s: float) -> np.ndarray:
        """Angular velocity of B with respect to F (inertial), in B (rad/s)."""
        _, phi = self.angles(float(t_s))
        wt = self.precession_rate * math.sin(self.beta)
        return np.array([-wt * math.cos(phi), wt * math.sin(phi), self.spin_rate])
