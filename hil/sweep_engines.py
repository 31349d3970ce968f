"""Where a sweep's points run: a local process pool (pebble, one process per core, a
per-point timeout that kills a hung point's process) or an existing Dask cluster
(``--engine dask``, the ``cluster`` extra). Each yields (point, result) as points finish;
a point that raises, dies or hangs is a failed result, never the campaign's end."""
from __future__ import annotations

import os
from abc import ABC, abstractmethod
from concurrent.futures import TimeoutError as FutureTimeout
from pathlib import Path

from hil.errors import InputError
from hil.sweep import Point, Sweep, _log_path, failed_row, run_point

ENGINES = ("local", "dask")


class EngineError(InputError):
    """The engine could not start (its package missing, the cluster not reachable)."""


def _error_text(e: BaseException) -> str:
    text = str(e).splitlines()[0] if str(e) else ""
    return f"{type(e).__name__}: {text}" if text else type(e).__name__


class Engine(ABC):
    #: how many points run at once (a search asks for this many at a time)
    parallelism: int = 1

    @abstractmethod
    def map(self, sweep: Sweep, points: list[Point], out: Path):
        """(point, result) for each of ``points``, in the order they finish."""

    def close(self) -> None:
        """Stop what is still running (Ctrl-C)."""


class LocalEngine(Engine):
    """``jobs`` worker processes (default: every core) from pebble's ProcessPool."""

    def __init__(self, jobs: int | None = None):
        try:
            import pebble
        except ImportError as e:
            raise EngineError(f"the local engine needs pebble ({e}): pip install pebble") from None
        self._pebble = pebble
        self.jobs = self.parallelism = jobs or len(os.sched_getaffinity(0))
        self._pool = None

    def map(self, sweep: Sweep, points: list[Point], out: Path):
        from concurrent.futures import as_completed

        self._pool = self._pebble.ProcessPool(max_workers=self.jobs)
        try:
            futures = {self._pool.schedule(run_point, args=(str(sweep.base), point.overrides,
                                                            str(_log_path(out, point)), sweep.keep_logs, sweep.window),
                                           timeout=sweep.timeout_s): point for point in points}
            for future in as_completed(futures):
                point = futures[future]
                try:
                    yield point, future.result()
                except FutureTimeout:
                    yield point, failed_row(f"timed out after {sweep.timeout_s:g} s (the point's process was killed)")
                except Exception as e:  # the point's process died or raised outside the run
                    yield point, failed_row(_error_text(e))
        finally:
            self.close()

    def close(self) -> None:
        if self._pool is not None:
            self._pool.stop()
            self._pool.join()
            self._pool = None


class DaskEngine(Engine):
    """An existing Dask cluster at ``address`` (default: ``DASK_SCHEDULER_ADDRESS``).
    ``logs = "shared"``: the workers write logs into ``out`` (a path they all see);
    ``"return"``: each log comes back to this process as bytes."""

    def __init__(self, address: str | None = None, logs: str = "shared"):
        try:
            from dask.distributed import Client
        except ImportError as e:
            raise EngineError(f"--engine dask needs dask.distributed ({e}): "
                              f"pip install 'hil-motor-runtime[cluster]'") from None
        address = address or os.environ.get("DASK_SCHEDULER_ADDRESS")
        if not address:
            raise EngineError("--engine dask: give --address tcp://HOST:PORT or set DASK_SCHEDULER_ADDRESS")
        try:
            self._client = Client(address, timeout="10s")
        except Exception as e:
            raise EngineError(f"--engine dask: cannot reach the scheduler at {address}: {_error_text(e)}") from None
        self.logs = logs
        self.parallelism = max(1, sum(self._client.nthreads().values()))

    def map(self, sweep: Sweep, points: list[Point], out: Path):
        from dask.distributed import as_completed

        futures = {}
        for point in points:
            f = self._client.submit(_dask_point, str(sweep.base), point.overrides, str(_log_path(out, point)),
                                    sweep.keep_logs, sweep.window, self.logs == "return", pure=False)
            futures[f] = point
        try:
            for future in as_completed(futures):
                point = futures[future]
                try:
                    yield point, future.result()
                except Exception as e:
                    yield point, failed_row(_error_text(e))
        finally:
            self._client.cancel(list(futures))

    def close(self) -> None:
        self._client.close()


def _dask_point(base: str, overrides, log_path: str, keep: str, window, return_log: bool) -> dict:
    """run_point on a Dask worker; with ``return_log`` the kept log comes back as bytes
    (written under a worker-local temporary name first)."""
    import tempfile

    if not return_log:
        Path(log_path).parent.mkdir(parents=True, exist_ok=True)
        return run_point(base, overrides, log_path, keep, window)
    with tempfile.TemporaryDirectory() as tmp:
        row = run_point(base, overrides, str(Path(tmp) / Path(log_path).name), keep, window)
        if row.get("log"):
            row["log_bytes"] = Path(row["log"]).read_bytes()
            row["log"] = None
        return row


def engine_for(name: str, jobs: int | None = None, address: str | None = None, logs: str = "shared") -> Engine:
    if name == "local":
        return LocalEngine(jobs)
    return DaskEngine(address, logs)
