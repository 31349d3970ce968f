"""What flows through one tick: joint state in, reference, torque out. Arrays in joint order."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True, slots=True)
class JointState:
    """Feedback at tick time: position [rad], velocity [rad/s], measured torque [N·m].

    ``age_ticks[i]`` counts the ticks since joint i last answered (0 = fresh).
    """

    q: np.ndarray
    qd: np.ndarray
    tau_meas: np.ndarray
    age_ticks: np.ndarray


@dataclass(frozen=True, slots=True)
class Reference:
    """Desired position [rad], velocity [rad/s] and acceleration [rad/s²]."""

    q_d: np.ndarray
    qd_d: np.ndarray
    qdd_d: np.ndarray


@dataclass(slots=True)
class ControlOutput:
    """Joint torques [N·m] before the safety layer, and the controller's logged internals."""

    tau: np.ndarray
    internals: dict[str, np.ndarray] = field(default_factory=dict)
