"""The safety layer between every controller and every driver.

Every tick, before the controller runs, :meth:`SafetyLayer.check` stops the run
when a driver reports a fault, when feedback is stale (a joint silent for more than ``max_stale_ticks``) or a
joint is outside its hard position limits; after the controller,
:meth:`SafetyLayer.apply` replaces a non-finite torque by zero (and reports it,
so the loop stops safely), ramps the torque limits in over ``soft_start_s``
after the start, limits how fast each torque may change (``torque_rate_limit_nm_s``)
and clamps each torque to its joint's limit. Soft position limits are not here yet.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hil.signals import JointState


@dataclass(frozen=True, slots=True)
class SafeCommand:
    tau_nm: np.ndarray  # what is sent to the drivers
    clamped: np.ndarray  # bool per joint: the request was changed
    non_finite: bool  # the controller produced NaN or Inf


class SafetyStop(Exception):
    """The safety layer stopped the run; ``str()`` says why, in one line."""


class SafetyLayer:
    def __init__(self, names: list[str], torque_limit_nm: np.ndarray, max_stale_ticks: int,
                 position_min_rad: np.ndarray, position_max_rad: np.ndarray, dt_s: float = 1e-3,
                 soft_start_s: float = 0.0, torque_rate_limit_nm_s: float | None = None):
        self.names = names
        self.limit = np.asarray(torque_limit_nm, dtype=float)
        self.max_stale_ticks = max_stale_ticks
        self.q_min, self.q_max = position_min_rad, position_max_rad
        self.soft_start_s = soft_start_s
        self.max_step_nm = None if torque_rate_limit_nm_s is None else torque_rate_limit_nm_s * dt_s
        self.last = np.zeros_like(self.limit)  # the drivers start at zero torque

    def check(self, state: JointState) -> str | None:
        """Why the run must stop now, or None."""
        if state.faults:
            return state.faults[0]
        stale = np.flatnonzero(state.age_ticks > self.max_stale_ticks)
        if stale.size:
            i = stale[0]
            return (f"no feedback from joint {self.names[i]} for {state.age_ticks[i]} ticks "
                    f"(limit {self.max_stale_ticks})")
        outside = np.flatnonzero((state.q < self.q_min) | (state.q > self.q_max))
        if outside.size:
            i = outside[0]
            return (f"joint {self.names[i]} at {state.q[i]:.4f} rad, outside its hard limits "
                    f"[{self.q_min[i]:g}, {self.q_max[i]:g}] rad")
        return None

    def apply(self, tau: np.ndarray, t_s: float = float("inf")) -> SafeCommand:
        """The torques to send at run time ``t_s`` [s] for the controller's ``tau``."""
        finite = np.isfinite(tau)
        safe = np.where(finite, tau, 0.0)
        if self.max_step_nm is not None:
            safe = np.minimum(np.maximum(safe, self.last - self.max_step_nm), self.last + self.max_step_nm)
        limit = self.limit
        if self.soft_start_s > 0.0 and t_s < self.soft_start_s:
            limit = limit * (t_s / self.soft_start_s)
        safe = np.minimum(np.maximum(safe, -limit), limit)
        finite &= np.isfinite(safe)  # a last net: nothing non-finite reaches a driver
        safe = np.where(finite, safe, 0.0)
        self.last = safe
        return SafeCommand(safe, (safe != tau) | ~finite, not bool(finite.all()))
