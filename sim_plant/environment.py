"""What the arm can touch: compliant surfaces acting on the end effector.

A :class:`Wall` is a half-plane in the arm's plane. Its ``normal`` is the unit
vector pointing into the wall; with penetration d = (x - point) . normal > 0
the wall pushes back with f_n = k_e d + b_e d' (never pulling: f_n >= 0), the
force on the end effector being -f_n normal (paper eq. 32: f_e = k_e x, with
some damping as real surfaces have). Tangential friction is Coulomb,
mu f_n against the sliding velocity (smoothed like the joints' friction).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Wall:
    point_m: np.ndarray  # a point on the surface
    normal: np.ndarray  # unit, into the wall
    stiffness_n_m: float  # k_e
    damping_n_s_m: float = 0.0  # b_e
    friction: float = 0.0  # mu
    slip_velocity_m_s: float = 0.005  # smoothing of sgn(v) in the friction

    def __post_init__(self):
        norm = float(np.linalg.norm(self.normal))
        if not norm > 0:
            raise ValueError("the wall's normal must not be zero")
        object.__setattr__(self, "normal", np.asarray(self.normal, dtype=float) / norm)
        object.__setattr__(self, "point_m", np.asarray(self.point_m, dtype=float))

    def normal_force_n(self, x: np.ndarray, xd: np.ndarray) -> float:
        """f_n >= 0 [N] the wall exerts along -normal on a tip at x [m] moving at xd [m/s]."""
        depth = float((x - self.point_m) @ self.normal)
        if depth <= 0.0:
            return 0.0
        return max(0.0, self.stiffness_n_m * depth + self.damping_n_s_m * float(xd @ self.normal))

    def force_on_tip(self, x: np.ndarray, xd: np.ndarray) -> np.ndarray:
        """The wall's force on the end effector [N], in the arm's base frame."""
        f_n = self.normal_force_n(x, xd)
        if f_n == 0.0:
            return np.zeros_like(x)
        n = self.normal
        F = -f_n * n
        if self.friction:
            v_t = xd - (xd @ n) * n
            speed = float(np.linalg.norm(v_t))
            if speed > 0.0:
                F = F - self.friction * f_n * math.tanh(speed / self.slip_velocity_m_s) * v_t / speed
        return F
