"""The loop's two clocks. Both schedule tick k at t_k = k / rate_hz exactly
(absolute deadlines: no accumulated drift)."""
from __future__ import annotations

import time
from abc import ABC, abstractmethod
from collections.abc import Callable


class Clock(ABC):
    def __init__(self, period_s: float):
        self.period_s = period_s
        self.wall_t0 = time.perf_counter()  # perf_counter() at start(): origin of measured times
        self.tick_s = 0.0  # the scheduled time of the tick in progress [s] (wait_tick's return)

    def start(self) -> None:
        """Make now t = 0."""
        self.wall_t0 = time.perf_counter()

    @abstractmethod
    def wait_tick(self, k: int) -> float:
        """Block until tick k is due; return its scheduled time t_k [s]."""

    @abstractmethod
    def lateness_s(self, k: int, started: float) -> float:
        """How late tick k started [s], given the ``time.perf_counter()`` its work began at."""

    @abstractmethod
    def overran(self, k: int) -> bool:
        """True if tick k's work is not finished by tick k+1's deadline (call at the tick's end)."""

    def next_tick(self, k: int) -> int:
        """The tick to run after tick k (call at the tick's end): k + 1 unless the clock
        skips the ones a stall has missed."""
        return k + 1

    @abstractmethod
    def settle(self, duration_s: float) -> None:
        """Give the drivers ``duration_s`` to answer frames already sent (before the loop starts)."""

    @abstractmethod
    def elapse(self, duration_s: float) -> None:
        """Let ``duration_s`` pass for the world (a damping stop after the loop)."""


class LockstepClock(Clock):
    """Simulated time: tick k advances the simulated world to t_k and returns at once.

    ``advance(t)`` moves the world to time t [s]; calling it with the present time
    lets it answer pending frames without moving.
    """

    def __init__(self, period_s: float, advance: Callable[[float], None]):
        super().__init__(period_s)
        self.advance = advance
        self.t = 0.0

    def wait_tick(self, k: int) -> float:
        t_k = self.tick_s = k * self.period_s
        if t_k > self.t:
            self.advance(t_k)
            self.t = t_k
        return t_k

    def lateness_s(self, k: int, started: float) -> float:
        return 0.0  # simulated time: every tick starts on time

    def overran(self, k: int) -> bool:
        return False

    def settle(self, duration_s: float) -> None:
        self.advance(self.t)

    def elapse(self, duration_s: float) -> None:
        self.t += duration_s
        self.advance(self.t)


class RealtimeClock(Clock):
    """Wall clock (``time.perf_counter``). Sleeps to ``spin_s`` before the deadline,
    then spins, because sleep overshoots by tens of microseconds. A ``spin_s`` of a
    period or more never sleeps: the loop keeps its core, and its caches and clock
    speed, which halves a tick's cost here (bench/bench.py), at the price of a core.

    ``advance`` (an in-process simulated plant's ``step_to``): the plant is served
    from the loop's own thread, so it never waits for the interpreter behind the
    loop. Tick k's wait first moves the plant to t_k, as the lockstep clock does
    (it takes the commands already sent and answers with the state at t_k), then
    sleeps to the deadline: the physics is lockstep's, the plant's cost falls in
    the idle part of the period, and a tick whose work and plant do not fit in
    the period overruns.
    """

    def __init__(self, period_s: float, spin_s: float = 2e-4, advance: Callable[[float], None] | None = None):
        super().__init__(period_s)
        self.spin_s = spin_s
        self.advance = advance
        self.t = 0.0  # the served plant's time [s]

    def wait_tick(self, k: int) -> float:
        t_k = self.tick_s = k * self.period_s
        if self.advance is not None and t_k > self.t:
            self.advance(t_k)
            self.t = t_k
        deadline = self.wall_t0 + t_k
        remaining = deadline - time.perf_counter()
        if remaining > self.spin_s:
            time.sleep(remaining - self.spin_s)
        while time.perf_counter() < deadline:
            pass
        return t_k

    def lateness_s(self, k: int, started: float) -> float:
        return started - self.wall_t0 - k * self.period_s

    def overran(self, k: int) -> bool:
        return time.perf_counter() - self.wall_t0 > (k + 1) * self.period_s

    def next_tick(self, k: int) -> int:
        """k + 1, or, when a whole period or more has been lost (the host stalled), the latest
        tick already due: the deadlines in between are skipped, not run back to back. Run
        back to back, they would send commands faster than the configured rate, count a
        plant that answers at its own pace as silent, and leave the reference behind the
        wall clock."""
        return _next_due(k, time.perf_counter() - self.wall_t0, self.period_s)

    def settle(self, duration_s: float) -> None:
        time.sleep(duration_s)
        if self.advance is not None:
            self.advance(self.t)  # answer what was sent, without moving the world

    def elapse(self, duration_s: float) -> None:
        time.sleep(duration_s)
        if self.advance is not None:
            self.t += duration_s
            self.advance(self.t)


def _next_due(k: int, elapsed_s: float, period_s: float) -> int:
    """The tick after tick k at ``elapsed_s`` into the run: k + 1, or the latest one due."""
    return max(k + 1, int(elapsed_s / period_s))


def measure_floor(duration_s: float, period_s: float, spin_s: float = 2e-4) -> dict[str, float]:
    """This machine's own timing floor: a bare loop that sleeps and spins to each
    deadline exactly as :class:`RealtimeClock` does, and does no work. Its lateness
    is what the OS and the interpreter cost before any tick does anything.

    Returns ``ticks`` (run: the deadlines a stall missed are skipped, as the clock's
    :meth:`RealtimeClock.next_tick` does), ``period_s``, lateness ``p50_us``, ``p99_us``,
    ``max_us`` and ``overrun_pct`` (the share of ticks that started more than one period
    late). Blocks for ``duration_s``.
    """
    n_periods = max(1, int(round(duration_s / period_s)))
    late = [0.0] * n_periods  # preallocated: no list growth inside the measurement
    t0 = time.perf_counter()
    k = n = 0
    while k < n_periods:
        deadline = t0 + k * period_s
        remaining = deadline - time.perf_counter()
        if remaining > spin_s:
            time.sleep(remaining - spin_s)
        while (now := time.perf_counter()) < deadline:
            pass
        late[n] = now - deadline
        n += 1
        k = _next_due(k, time.perf_counter() - t0, period_s)
    late = sorted(late[:n])
    pct = lambda p: late[min(n - 1, int(p / 100.0 * n))] * 1e6  # noqa: E731
    return {"ticks": float(n), "period_s": period_s, "p50_us": pct(50), "p99_us": pct(99), "max_us": late[-1] * 1e6,
            "overrun_pct": 100.0 * sum(1 for x in late if x > period_s) / n}
