"""Robust adaptation for the Lyapunov laws (the paper's limitations, section 2.4).

Both off by default, so the laws are exactly the paper's:

* projection: a_hat is kept inside [a_min, a_max] (per parameter). Projection onto
  a box that holds the true a only shrinks a~, so V' <= -S^T K_D S still holds.
* sigma-modification: a_hat' = -P (Y^T S + sigma (a_hat - a_hat0)), a leak toward
  the prior that keeps a_hat bounded without persistent excitation (V then only
  decreases outside a ball whose size grows with sigma).
* restart on payload events: a grasp changes a (the paper: "the time sets back
  to zero and a becomes constant again"), so for ``restart_s`` after a
  payload_attach / payload_release event the adaptation gain is multiplied by
  ``restart_gain``; V is not monotonic across that window (P changes in it).
  The window counts :meth:`Adaptation.step` calls: ticks on which a law holds
  a_hat (stale feedback, a singularity hold) do not use up the boosted learning.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hil.table import Table

PAYLOAD_EVENTS = ("payload_attach", "payload_release")


@dataclass(frozen=True)
class RobustAdaptation:
    a_min: np.ndarray | None
    a_max: np.ndarray | None
    sigma: float
    restart_gain: float
    restart_s: float  # 0: no restart

    @staticmethod
    def parse(t: Table, names: list[str]) -> RobustAdaptation:
        each = f"parameter: {', '.join(names)}"
        a_min = t.per_joint("a_min", len(names), None, each=each,
                            doc="lower end of the box â is projected onto, per parameter (none: unbounded)")
        a_max = t.per_joint("a_max", len(names), None, each=each,
                            doc="upper end of the box â is projected onto, per parameter (none: unbounded)")
        if a_min is not None and a_max is not None and np.any(a_min > a_max):
            raise t.error("a_max", "must be >= a_min for every parameter")
        return RobustAdaptation(
            a_min, a_max,
            t.number("sigma", 0.0, min=0.0, doc="σ: the leak of â toward a_hat0, â' = −P (Yᵀ S + σ (â − â0)) (0: off)"),
            t.number("restart_gain", 10.0, min=1.0,
                     doc="factor on the adaptation gain P for restart_s after a payload event"),
            t.number("restart_s", 0.0, min=0.0,
                     doc="how long P is boosted after a payload_attach or payload_release (0: never)"))

    def project(self, a_hat: np.ndarray) -> np.ndarray:
        if self.a_min is not None:
            a_hat = np.maximum(a_hat, self.a_min)
        if self.a_max is not None:
            a_hat = np.minimum(a_hat, self.a_max)
        return a_hat


class Adaptation:
    """a_hat and its update a_hat += dt * (-P (Y^T S + sigma (a_hat - a_hat0))), projected."""

    def __init__(self, P: np.ndarray, a_hat0: np.ndarray, robust: RobustAdaptation, dt: float):
        self.P, self.a_hat0, self.robust, self.dt = P, a_hat0, robust, dt
        self.a_hat = robust.project(a_hat0.copy())
        self.boost_ticks = 0
        self._minus_P, self._minus_P_of = -P, P  # -P, and the P it was taken of

    def notify(self, kind: str) -> None:
        if kind in PAYLOAD_EVENTS and self.robust.restart_s > 0:
            self.boost_ticks = int(round(self.robust.restart_s / self.dt))

    def step(self, YtS: np.ndarray) -> None:
        """Advance a_hat by one tick given Y^T S (joint space) or its task-space equivalent.
        A tick that must not adapt (stale feedback) does not call it: a_hat then stays, to the bit."""
        if self.boost_ticks > 0:
            minus_P = -(self.P * self.robust.restart_gain)
        else:  # -(P * 1.0) is -P, to the bit: negated once while P stays the same array
            if self._minus_P_of is not self.P:
                self._minus_P, self._minus_P_of = -self.P, self.P
            minus_P = self._minus_P
        self.boost_ticks = max(0, self.boost_ticks - 1)
        a_dot = minus_P * (YtS + self.robust.sigma * (self.a_hat - self.a_hat0))
        self.a_hat = self.robust.project(self.a_hat + self.dt * a_dot)
