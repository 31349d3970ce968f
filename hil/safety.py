"""The safety layer between every controller and every driver.

This issue's layer clamps torque to each joint's limit and replaces any
non-finite torque by zero (and reports it, so the loop can stop safely).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, slots=True)
class SafeCommand:
    tau_nm: np.ndarray  # what is sent to the drivers
    clamped: np.ndarray  # bool per joint: the request was changed
    non_finite: bool  # the controller produced NaN or Inf


class TorqueClamp:
    def __init__(self, torque_limit_nm: np.ndarray):
        self.limit = np.asarray(torque_limit_nm, dtype=float)

    def apply(self, tau: np.ndarray) -> SafeCommand:
        finite = np.isfinite(tau)
        safe = np.minimum(np.maximum(np.where(finite, tau, 0.0), -self.limit), self.limit)
        return SafeCommand(safe, (safe != tau) | ~finite, not bool(finite.all()))
