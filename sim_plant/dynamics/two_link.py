"""Planar two-link arm (paper eq. 9; Slotine and Li's example arm).

Absolute link angles are q1 and q1 + q2; link i's centre of mass sits c_i from
its joint at angle delta_i off the link axis. With h = m2 l1 c2:

    H11 = I1 + m1 c1^2 + I2 + m2 (l1^2 + c2^2) + 2 h cos(q2 + delta2)
    H12 = I2 + m2 c2^2 + h cos(q2 + delta2)
    H22 = I2 + m2 c2^2
    C   = h sin(q2 + delta2) [[-q2', -(q1' + q2')], [q1', 0]]      (H' - 2C skew)
    g1  = g [m1 c1 cos(q1 + delta1) + m2 (l1 cos q1 + c2 cos(q1 + q2 + delta2))]
    g2  = g m2 c2 cos(q1 + q2 + delta2)
"""
from __future__ import annotations

import math

import numpy as np

from sim_plant.dynamics.base import ArmModel, Link


class TwoLink(ArmModel):
    n = 2

    def __init__(self, links: list[Link], gravity_m_s2: float, coulomb_velocity_rad_s: float = 0.01):
        super().__init__(links, gravity_m_s2, coulomb_velocity_rad_s)
        l1, l2 = self.links
        self._h = l2.mass * l1.length * l2.com
        self._H22 = l2.inertia + l2.mass * l2.com**2
        self._H11_const = l1.inertia + l1.mass * l1.com**2 + self._H22 + l2.mass * l1.length**2
        g = self.gravity_m_s2
        self._g1c, self._g1l, self._g2c = g * l1.mass * l1.com, g * l2.mass * l1.length, g * l2.mass * l2.com
        self._d1, self._d2 = l1.com_angle_rad, l2.com_angle_rad

    def inertia_matrix(self, q: np.ndarray) -> np.ndarray:
        hc = self._h * math.cos(q[1] + self._d2)
        H12 = self._H22 + hc
        return np.array([[self._H11_const + 2.0 * hc, H12], [H12, self._H22]])

    def coriolis_matrix(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        hs = self._h * math.sin(q[1] + self._d2)
        return np.array([[-hs * qd[1], -hs * (qd[0] + qd[1])], [hs * qd[0], 0.0]])

    def gravity_torque(self, q: np.ndarray) -> np.ndarray:
        c12 = math.cos(q[0] + q[1] + self._d2)
        g2 = self._g2c * c12
        return np.array([self._g1c * math.cos(q[0] + self._d1) + self._g1l * math.cos(q[0]) + g2, g2])

    def potential_energy(self, q: np.ndarray) -> float:
        return (self._g1c * math.sin(q[0] + self._d1) + self._g1l * math.sin(q[0])
                + self._g2c * math.sin(q[0] + q[1] + self._d2))

    def acceleration(self, q: np.ndarray, qd: np.ndarray, tau: np.ndarray) -> np.ndarray:
        # Closed-form 2x2 solve: the integrator's hot path, four calls per RK4 step.
        q1, q2 = q
        w1, w2 = qd
        hc = self._h * math.cos(q2 + self._d2)
        hs = self._h * math.sin(q2 + self._d2)
        H11, H12, H22 = self._H11_const + 2.0 * hc, self._H22 + hc, self._H22
        c12 = math.cos(q1 + q2 + self._d2)
        v, b, fc = self.coulomb_velocity_rad_s, self.viscous, self.coulomb
        f1 = b[0] * w1 + fc[0] * math.tanh(w1 / v)
        f2 = b[1] * w2 + fc[1] * math.tanh(w2 / v)
        r1 = tau[0] + hs * (2.0 * w1 * w2 + w2 * w2) - f1 - (
            self._g1c * math.cos(q1 + self._d1) + self._g1l * math.cos(q1) + self._g2c * c12)
        r2 = tau[1] - hs * w1 * w1 - f2 - self._g2c * c12
        det = H11 * H22 - H12 * H12
        return np.array([(H22 * r1 - H12 * r2) / det, (H11 * r2 - H12 * r1) / det])

    def with_tip_mass(self, mass: float) -> TwoLink:
        return TwoLink([self.links[0], self.links[1].with_tip_mass(mass)],
                       self.gravity_m_s2, self.coulomb_velocity_rad_s)
