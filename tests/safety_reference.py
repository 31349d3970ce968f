"""A frozen copy of hil/safety.py before its fast paths (issue 12), the reference
:mod:`test_safety_fast_path` holds the fast paths to: every verdict, message, torque and
internal update of the layer must be what this one gives. Do not edit (except to
follow a deliberate change of the semantics in hil/safety.py)."""
# ruff: noqa
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hil.signals import JointState


@dataclass(frozen=True)
class SafetyLimits:
    """Per-joint arrays in joint order; ``inf`` (or 0 for the counts) disables a check."""

    torque_nm: np.ndarray
    position_min_rad: np.ndarray  # hard limits
    position_max_rad: np.ndarray
    soft_min_rad: np.ndarray  # braking limits, inside the hard ones
    soft_max_rad: np.ndarray
    velocity_max_rad_s: np.ndarray
    brake_damping_nm_s_rad: np.ndarray
    max_stale_ticks: int
    dt_s: float = 1e-3
    soft_start_s: float = 0.0
    torque_rate_limit_nm_s: float | None = None
    encoder_jump_rad: float = np.inf
    frozen_feedback_ticks: int = 0
    overrun_limit: int = 0
    overrun_grace_s: float = 1.0
    encoder_jump_gap_s: float = 0.02  # the longest feedback gap the trapezoid rule judges
    feedback_period_ticks: np.ndarray | None = None  # per joint, ticks between fresh readings (None: 1)
    soft_k_position: np.ndarray | None = None  # 1/s per joint: spring-damper soft limits where > 0
    soft_k_velocity: np.ndarray | None = None  # N·m·s/rad per joint

    @classmethod
    def simple(cls, torque_nm, max_stale_ticks: int, **kw) -> "SafetyLimits":
        """Torque limits and staleness only; everything else as given in ``kw`` or off."""
        n = len(torque_nm)
        inf = np.full(n, np.inf)
        base = dict(position_min_rad=-inf, position_max_rad=inf, soft_min_rad=-inf, soft_max_rad=inf,
                    velocity_max_rad_s=inf, brake_damping_nm_s_rad=np.zeros(n))
        return cls(np.asarray(torque_nm, dtype=float), max_stale_ticks=max_stale_ticks, **{**base, **kw})


@dataclass(frozen=True, slots=True)
class SafeCommand:
    tau_nm: np.ndarray  # what is sent to the drivers
    clamped: np.ndarray  # bool per joint: the request was changed
    non_finite: bool  # the controller produced NaN or Inf
    events: tuple[tuple[str, str], ...] = ()  # (kind, message): a joint entered its soft-limit zone


#: how far back inside a soft limit a joint must come before its next excursion is reported again
SOFT_LIMIT_REARM_RAD = 0.02


class SafetyStop(Exception):
    """The safety layer stopped the run; ``str()`` says why, in one line."""


class SafetyLayer:
    def __init__(self, names: list[str], limits: SafetyLimits):
        self.names = names
        self.lim = limits
        n = len(names)
        self.max_step_nm = None if limits.torque_rate_limit_nm_s is None else limits.torque_rate_limit_nm_s * limits.dt_s
        self.last = np.zeros(n)  # the drivers start at zero torque
        self.overruns = 0
        self._braking = np.zeros(n, dtype=bool)
        self._prev: tuple[np.ndarray, np.ndarray] | None = None  # last fresh (q, qd)
        self._since = np.zeros(n, dtype=np.int64)  # ticks since the last fresh reading
        # the longest gap (ticks) the trapezoid rule judges: encoder_jump_gap_s, at least one
        # tick and two of the joint's feedback periods (a slow loop or cyclic feedback stays judged)
        period = np.ones(n) if limits.feedback_period_ticks is None else np.asarray(limits.feedback_period_ticks)
        self._trapezoid_ticks = np.maximum(np.floor(limits.encoder_jump_gap_s / limits.dt_s + 1e-9),
                                           np.maximum(1, 2 * period))
        self._frozen = np.zeros(n, dtype=np.int64)
        self._tau_at_freeze = np.zeros(n)
        self._spring = np.zeros(n, dtype=bool) if limits.soft_k_position is None else \
            (np.asarray(limits.soft_k_position) > 0) & (np.asarray(limits.soft_k_velocity) > 0)

    def check(self, state: JointState) -> str | None:
        """Why the run must stop now, or None."""
        lim = self.lim
        if state.faults:
            return state.faults[0]
        stale = np.flatnonzero(state.age_ticks > lim.max_stale_ticks)
        if stale.size:
            i = stale[0]
            return (f"no feedback from joint {self.names[i]} for {state.age_ticks[i]} ticks "
                    f"(limit {lim.max_stale_ticks})")
        q, qd = state.q, state.qd
        bad = np.flatnonzero(~(np.isfinite(q) & np.isfinite(qd)))
        if bad.size:  # a float protocol (ODrive, HSP) can carry NaN: nothing downstream can judge it
            i = bad[0]
            return f"joint {self.names[i]} reported a non-finite reading (position {q[i]}, velocity {qd[i]})"
        outside = np.flatnonzero((q < lim.position_min_rad) | (q > lim.position_max_rad))
        if outside.size:
            i = outside[0]
            return (f"joint {self.names[i]} at {q[i]:.4f} rad, outside its hard limits "
                    f"[{lim.position_min_rad[i]:g}, {lim.position_max_rad[i]:g}] rad")
        fast = np.flatnonzero(np.abs(qd) > lim.velocity_max_rad_s)
        if fast.size:
            i = fast[0]
            return f"joint {self.names[i]} at {qd[i]:.3f} rad/s, beyond its velocity limit {lim.velocity_max_rad_s[i]:g} rad/s"
        return self._check_encoders(state)

    def _check_encoders(self, state: JointState) -> str | None:
        lim = self.lim
        fresh = state.age_ticks == 0
        self._since += 1
        problem = None
        if self._prev is not None:
            q0, qd0 = self._prev
            # Where the joint should be from its last fresh reading, by the trapezoid rule.
            # A joint accelerating at A leaves that by up to A T^2 / 4: 0.1 rad at 1000 rad/s² over 20 ms.
            T = self._since * lim.dt_s
            predicted = q0 + 0.5 * (qd0 + state.qd) * T
            short = self._since <= self._trapezoid_ticks
            off = np.where(short, np.abs(state.q - predicted) > lim.encoder_jump_rad,
                           np.abs(state.q - q0) > lim.encoder_jump_rad + lim.velocity_max_rad_s * T)
            jump = np.flatnonzero(fresh & off)
            if jump.size:
                i = jump[0]
                if short[i]:
                    problem = (f"encoder jump on joint {self.names[i]}: {state.q[i] - predicted[i]:+.4f} rad beyond "
                               f"what its velocity explains in {self._since[i]} ticks "
                               f"(limit {lim.encoder_jump_rad:g} rad)")
                else:
                    problem = (f"encoder jump on joint {self.names[i]}: moved {state.q[i] - q0[i]:+.4f} rad in "
                               f"{self._since[i]} ticks without feedback, more than its velocity limit "
                               f"{lim.velocity_max_rad_s[i]:g} rad/s allows (plus {lim.encoder_jump_rad:g} rad)")
            if lim.frozen_feedback_ticks:
                same = fresh & (state.q == q0) & (state.qd == qd0)
                starting = same & (self._frozen == 0)
                self._tau_at_freeze[starting] = self.last[starting]
                self._frozen = np.where(same, self._frozen + 1, np.where(fresh, 0, self._frozen))
                moved = np.abs(self.last - self._tau_at_freeze) > 0.05 * lim.torque_nm
                stuck = np.flatnonzero((self._frozen >= lim.frozen_feedback_ticks) & moved)
                if stuck.size and problem is None:
                    i = stuck[0]
                    problem = (f"feedback of joint {self.names[i]} frozen for {self._frozen[i]} ticks while its torque "
                               f"moved {self.last[i] - self._tau_at_freeze[i]:+.3f} N·m (stuck encoder or jammed joint)")
        if self._prev is None:
            self._prev = (state.q.copy(), state.qd.copy())
        else:
            self._prev[0][fresh], self._prev[1][fresh] = state.q[fresh], state.qd[fresh]
        self._since[fresh] = 0
        return problem

    def overrun(self, t_s: float, overran: bool) -> str | None:
        """The overrun policy: why the run must stop after this tick, or None."""
        if not overran or not self.lim.overrun_limit or t_s < self.lim.overrun_grace_s:
            return None
        self.overruns += 1
        if self.overruns >= self.lim.overrun_limit:
            return (f"{self.overruns} overruns after the {self.lim.overrun_grace_s:g} s grace period "
                    f"(limit {self.lim.overrun_limit})")
        return None

    def apply(self, tau: np.ndarray, t_s: float = float("inf"), state: JointState | None = None) -> SafeCommand:
        """The torques to send at run time ``t_s`` [s] for the controller's ``tau``."""
        lim = self.lim
        finite = np.isfinite(tau)
        safe = np.where(finite, tau, 0.0)
        events, lower, upper = (), -np.inf, np.inf
        if state is not None:
            lower, upper, events = self._soft_bounds(state)
            safe = np.minimum(np.maximum(safe, lower), upper)
        if self.max_step_nm is not None:
            safe = np.minimum(np.maximum(safe, self.last - self.max_step_nm), self.last + self.max_step_nm)
            safe = np.minimum(np.maximum(safe, lower), upper)  # the soft limits win over the rate limit
        limit = lim.torque_nm
        if lim.soft_start_s > 0.0 and t_s < lim.soft_start_s:
            limit = limit * (t_s / lim.soft_start_s)
        safe = np.minimum(np.maximum(safe, -limit), limit)
        finite &= np.isfinite(safe)  # a last net: nothing non-finite reaches a driver
        safe = np.where(finite, safe, 0.0)
        self.last = safe
        return SafeCommand(safe, (safe != tau) | ~finite, not bool(finite.all()), events)

    def _soft_bounds(self, state: JointState) -> tuple[np.ndarray, np.ndarray, tuple]:
        """The torque bounds of the soft limits [N·m] and the soft_limit events: beyond a soft
        limit no torque outward and damping while moving outward; or, where soft_k_position is
        set, the spring-damper bounds of the module docstring."""
        lim, q, qd = self.lim, state.q, state.qd
        brake = -lim.brake_damping_nm_s_rad * qd
        high, low = q > lim.soft_max_rad, q < lim.soft_min_rad
        spring = self._spring
        upper = np.where(high & ~spring, np.minimum(brake, 0.0), np.inf)
        lower = np.where(low & ~spring, np.maximum(brake, 0.0), -np.inf)
        if spring.any():
            k_p, k_v, v_lim = lim.soft_k_position, lim.soft_k_velocity, lim.velocity_max_rad_s
            with np.errstate(invalid="ignore"):  # 0 * inf on the joints without it (not used)
                v_max = np.clip(-k_p * (q - lim.soft_max_rad), -v_lim, v_lim)
                v_min = np.clip(-k_p * (q - lim.soft_min_rad), -v_lim, v_lim)
                s_upper, s_lower = -k_v * (qd - v_max), -k_v * (qd - v_min)
                upper = np.where(spring, np.maximum(s_lower, s_upper), upper)
                lower = np.where(spring, s_lower, lower)
        # one event per excursion: re-armed once the joint is back inside by SOFT_LIMIT_REARM_RAD,
        # so a controller leaning on the limit (a limit cycle across it) does not flood the log
        beyond = high | low
        entered = np.flatnonzero(beyond & ~self._braking)
        well_inside = (q < lim.soft_max_rad - SOFT_LIMIT_REARM_RAD) & (q > lim.soft_min_rad + SOFT_LIMIT_REARM_RAD)
        self._braking = beyond | (self._braking & ~well_inside)
        events = tuple(("soft_limit", f"joint {self.names[i]} at {q[i]:.4f} rad passed its soft limit "
                                      f"[{lim.soft_min_rad[i]:g}, {lim.soft_max_rad[i]:g}] rad: "
                                      f"{'held by its spring-damper bounds' if spring[i] else 'braking'}")
                       for i in entered)
        return lower, upper, events
