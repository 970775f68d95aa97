"""Attitude sensor core: measured attitude of B in F (20 arcsec 3σ per axis) and body rate
(0.01°/s 3σ per axis). No timing errors: the measurement carries the truth's stamp."""
from __future__ import annotations

import math

import numpy as np

from starshade_msgs_py.types import Attitude

from .config import AttitudeSensorConfig


def quat_multiply(q: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Hamilton product q ⊗ r of (x, y, z, w) quaternions (apply r first, then q). Written out
    in scalars: np.cross costs more than the whole product at this size."""
    x1, y1, z1, w1 = np.asarray(q, float).tolist()
    x2, y2, z2, w2 = np.asarray(r, float).tolist()
    return np.array([w1 * x2 + w2 * x1 + y1 * z2 - z1 * y2,
                     w1 * y2 + w2 * y1 + z1 * x2 - x1 * z2,
                     w1 * z2 + w2 * z1 + x1 * y2 - y1 * x2,
                     w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2])


def rotation_vector_to_quat(theta: np.ndarray) -> np.ndarray:
    """(x, y, z, w) quaternion of the rotation by |θ| rad about θ/|θ|."""
    theta = np.asarray(theta, float)
    # sqrt(θ·θ) is how numpy.linalg.norm computes a vector's norm, without its dispatch overhead
    angle = math.sqrt(theta.dot(theta))
    tx, ty, tz = theta.tolist()
    if angle < 1e-12:
        return np.array([0.5 * tx, 0.5 * ty, 0.5 * tz, 1.0])   # first order; exact to 1e-24 here
    c = np.sin(0.5 * angle) / angle
    return np.array([c * tx, c * ty, c * tz, np.cos(0.5 * angle)])


class AttitudeSensor:
    """measured q = q_true ⊗ δq(θ), θ ~ N(0, σ²·I) in body axes (a star-tracker-like error about
    the body's own axes); measured rate = true rate + N(0, σ_ω²·I) in B. The covariances σ²·I are
    filled (quaternion_cov is the small-angle rotation-vector covariance, rad²)."""

    def __init__(self, config: AttitudeSensorConfig, rng: np.random.Generator):
        self.config = config
        self._rng = rng
        self._att_cov = np.eye(3) * config.attitude_sigma_rad ** 2
        self._rate_cov = np.eye(3) * config.rate_sigma_rad_s ** 2

    def observe(self, attitude: Attitude) -> Attitude:
        """The measured attitude: the true one with the sensor's noise, stamped at the tick."""
        theta = self._rng.normal(0.0, self.config.attitude_sigma_rad, 3)
        q = quat_multiply(np.asarray(attitude.quaternion, float), rotation_vector_to_quat(theta))
        q /= math.sqrt(q.dot(q))
        rate = np.asarray(attitude.body_rate, float) + self._rng.normal(0.0, self.config.rate_sigma_rad_s, 3)
        return Attitude(stamp_ns=attitude.stamp_ns, quaternion=q, body_rate=rate,
                        quaternion_cov=self._att_cov.copy(), rate_cov=self._rate_cov.copy())
