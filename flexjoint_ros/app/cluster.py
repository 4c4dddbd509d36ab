"""Run a chunked study (``core/montecarlo``) in this process or on ``dask.distributed``.

The work goes out as chunks of vectorised runs, never one task per run. At
most a few chunks per worker are in flight, and each result is copied into the
per-run table and released as it arrives, so memory does not grow with the
number of chunks. A worker that dies mid-chunk loses nothing: the scheduler
runs its chunk again elsewhere (``retries`` more for a chunk that raised), and
the result is the same to the bit, since a run's result depends on its index
and the seed only.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import math
import os
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from flexjoint_ros.core.montecarlo import METRICS, Study
from flexjoint_ros.errors import ClusterError, ParameterError

FloatArray = NDArray[np.float64]
_IMPORTED = time.perf_counter()

__all__ = [
    "Execution",
    "add_cluster_options",
    "chunk_bounds",
    "estimate",
    "execution_from_args",
    "format_estimate",
    "run_study",
    "since_process_start",
    "started_workers",
]

#: The largest chunk by default: past about a thousand runs a batch is no faster per run.
CHUNK_MAX = 1000
#: The smallest by default: a batch costs about 0.55 s of fixed work for a 10 s run (its
#: 10 000 steps of numpy calls) and 2 ms a run, so a chunk of fewer runs is mostly overhead.
CHUNK_MIN = 250
#: Chunks in flight per worker: one running, one queued behind it.
IN_FLIGHT = 2


@dataclass(frozen=True)
class Execution:
    """Where a study runs: ``workers=0`` in this process; ``workers=N`` on a local
    cluster of N single-threaded worker processes (None: one per core); ``scheduler``
    an existing ``dask scheduler``'s address (its workers; ``workers`` is ignored)."""

    workers: int | None = None
    scheduler: str | None = None
    chunk_size: int | None = None
    retries: int = 2
    #: seconds to reach a scheduler, and then to see its first worker
    connect_timeout: float = 10.0

    def __post_init__(self) -> None:
        if self.workers is not None and (isinstance(self.workers, bool) or self.workers < 0):
            msg = f"--workers must be a whole number >= 0 (0: in this process), got {self.workers!r}"
            raise ParameterError(msg)
        if self.chunk_size is not None and self.chunk_size < 1:
            msg = f"--chunk-size must be >= 1 run, got {self.chunk_size!r}"
            raise ParameterError(msg)
        if self.scheduler is not None and "://" not in self.scheduler:
            msg = f"--scheduler takes an address such as tcp://host:8786, got {self.scheduler!r}"
            raise ParameterError(msg)

    @property
    def in_process(self) -> bool:
        return self.scheduler is None and self.workers == 0

    @property
    def local_workers(self) -> int:
        return self.workers if self.workers else max(1, os.cpu_count() or 1)

    def chunk_for(self, runs: int, workers: int) -> int:
        """The chunk size asked for; else four chunks a worker, each of CHUNK_MIN to CHUNK_MAX
        runs, but never more than one worker's share (a small study: one chunk each)."""
        if self.chunk_size is not None:
            return self.chunk_size
        w = max(1, workers)
        return max(1, min(CHUNK_MAX, max(CHUNK_MIN, math.ceil(runs / (4 * w))), math.ceil(runs / w)))

    def describe(self, workers: int) -> str:
        if self.in_process:
            return "in this process"
        if self.scheduler is not None:
            return f"on the scheduler at {self.scheduler} ({workers} workers)"
        return f"on a local Dask cluster of {workers} worker process{'es' if workers != 1 else ''}"


def add_cluster_options(p: argparse.ArgumentParser) -> None:
    """``--workers``, ``--scheduler``, ``--chunk-size``: the same for every study command."""
    p.add_argument(
        "--workers",
        type=int,
        default=None,
        help="local Dask worker processes (default: one per core; 0: run in this process, no Dask)",
    )
    p.add_argument(
        "--scheduler", default=None, help="an existing Dask scheduler, e.g. tcp://host:8786 (its workers run it)"
    )
    p.add_argument(
        "--chunk-size", type=int, default=None, help="runs per task (default: up to 1000, several chunks per worker)"
    )


def execution_from_args(args: argparse.Namespace) -> Execution:
    return Execution(workers=args.workers, scheduler=args.scheduler, chunk_size=args.chunk_size)


def chunk_bounds(runs: int, chunk: int) -> list[tuple[int, int]]:
    return [(a, min(a + chunk, runs)) for a in range(0, runs, chunk)]


def _run_chunk(study: Study, start: int, stop: int) -> tuple[int, int, dict[str, FloatArray]]:
    """The task a worker runs (module level: it pickles by reference)."""
    return start, stop, study.run_chunk(start, stop)


@contextlib.contextmanager
def _client(execution: Execution) -> Iterator[Any]:
    """A ``distributed.Client`` on the asked cluster, closed (with a local cluster) on exit."""
    from distributed import Client, LocalCluster

    if execution.scheduler is not None:
        try:
            client = Client(execution.scheduler, timeout=f"{execution.connect_timeout}s")
        except (OSError, TimeoutError) as exc:
            msg = f"no Dask scheduler answered at {execution.scheduler}: {exc}"
            raise ClusterError(msg) from None
        try:
            try:
                client.wait_for_workers(1, timeout=execution.connect_timeout)
            except TimeoutError:
                waited = execution.connect_timeout
                msg = f"the Dask scheduler at {execution.scheduler} has no workers (waited {waited:g} s)"
                raise ClusterError(msg) from None
            yield client
        finally:
            client.close()
        return
    # 127.0.0.1 only, as the runs' own isolation rule; no dashboard (a port nobody asked for)
    with (
        LocalCluster(
            n_workers=execution.local_workers,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address=None,
            silence_logs=logging.ERROR,
        ) as cluster,
        Client(cluster) as client,
    ):
        yield client


@contextlib.contextmanager
def started_workers(execution: Execution) -> Iterator[int]:
    """The execution's workers started, as a study would start them (0: this process)."""
    if execution.in_process:
        yield 0
        return
    with _client(execution) as client:
        yield _worker_count(client)


def since_process_start() -> float:
    """Wall seconds since this process started (Linux: /proc; elsewhere since this module's import),
    so that an estimate of a whole command counts the interpreter's start and its imports too."""
    try:
        stat = Path("/proc/self/stat").read_text().rsplit(")", 1)[1].split()
        uptime = float(Path("/proc/uptime").read_text().split()[0])
        return max(0.0, uptime - int(stat[19]) / os.sysconf("SC_CLK_TCK"))
    except (OSError, ValueError, IndexError):
        return time.perf_counter() - _IMPORTED


def _worker_count(client: Any) -> int:
    return max(1, len(client.scheduler_info(n_workers=-1).get("workers", {})))


def run_study(
    study: Study,
    execution: Execution,
    *,
    progress: bool = True,
    desc: str = "runs",
    on_start: Callable[[int, int], None] | None = None,
) -> dict[str, FloatArray]:
    """Every run's parameters and metrics, as columns in run order.

    ``on_start(workers, chunk)`` is called once the workers are known.
    """
    runs = study.runs
    table: dict[str, FloatArray] = {"run": np.arange(runs, dtype=np.float64)}
    for name in (*study.parameter_names, *METRICS):
        table[name] = np.full(runs, np.nan)

    def store(start: int, stop: int, part: dict[str, FloatArray]) -> None:
        for name, values in part.items():
            table[name][start:stop] = values

    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=runs, unit="run", desc=desc, smoothing=0.1)
    try:
        if execution.in_process:
            chunk = execution.chunk_for(runs, 1)
            if on_start is not None:
                on_start(0, chunk)
            for a, b in chunk_bounds(runs, chunk):
                store(*_run_chunk(study, a, b))
                if bar is not None:
                    bar.update(b - a)
            return table
        with _client(execution) as client:
            workers = _worker_count(client)
            chunk = execution.chunk_for(runs, workers)
            if on_start is not None:
                on_start(workers, chunk)
            _distribute(client, study, chunk_bounds(runs, chunk), workers, execution.retries, store, bar)
        return table
    finally:
        if bar is not None:
            bar.close()


def _distribute(
    client: Any,
    study: Study,
    bounds: list[tuple[int, int]],
    workers: int,
    retries: int,
    store: Callable[[int, int, dict[str, FloatArray]], None],
    bar: Any,
) -> None:
    from concurrent.futures import CancelledError

    from distributed import as_completed

    # The study is sent to every worker once, not once per chunk. A worker's death can take the
    # scattered copy with it, and the chunks that need it are then cancelled, not retried
    # (dask/distributed#3149): such a chunk is sent again with a fresh copy, up to ``retries`` times.
    remote = client.scatter(study, broadcast=True, hash=False)
    todo = iter(bounds)
    flight = as_completed()
    tag = f"{int(time.time() * 1e3):x}"
    attempts: dict[tuple[int, int], int] = {}
    chunk_of: dict[str, tuple[int, int]] = {}  # a future's key -> its chunk

    def submit(chunk: tuple[int, int] | None = None) -> None:
        nxt = next(todo, None) if chunk is None else chunk
        if nxt is not None:
            a, b = nxt
            n = attempts[nxt] = attempts.get(nxt, -1) + 1
            key = f"flexjoint-chunk-{tag}-{a}-{b}-{n}"
            chunk_of[key] = nxt
            flight.add(client.submit(_run_chunk, remote, a, b, key=key, retries=retries, pure=False))

    for _ in range(IN_FLIGHT * workers):
        submit()
    for future in flight:
        try:
            start, stop, part = future.result()
        except CancelledError as exc:
            chunk = chunk_of.pop(future.key)
            if attempts[chunk] >= retries:
                msg = f"a chunk of the study was cancelled {retries + 1} times: {type(exc).__name__}: {exc}"
                raise ClusterError(msg) from exc
            if remote.status != "finished":  # the copy was lost with its workers (submit reads the new one)
                remote = client.scatter(study, broadcast=True, hash=False)
            submit(chunk)
            continue
        except Exception as exc:
            msg = f"a chunk of the study failed after {retries} retries: {type(exc).__name__}: {exc}"
            raise ClusterError(msg) from exc
        future.release()
        chunk_of.pop(future.key, None)
        store(start, stop, part)
        if bar is not None:
            bar.update(stop - start)
        submit()


def estimate(
    study: Study, *, calibrate: Study, duration_ratio: float, workers: int, chunk: int, after_runs: int = 0
) -> dict[str, Any]:
    """How long the study's runs should take on ``workers`` workers in chunks of ``chunk``.

    A chunk costs a fixed part (its steps of numpy calls) and a part per run; both are read off
    two chunks of ``calibrate`` (the same runs, shorter) timed here on one thread, as a worker
    runs them, and scaled to the study's duration. ``after_runs``: runs simulated again here
    afterwards (the worst runs, for a figure), at the full duration."""
    from threadpoolctl import threadpool_limits

    big = max(1, min(chunk, calibrate.runs))
    small = max(1, min(big // 8, 32)) if big > 1 else 1
    with threadpool_limits(limits=1):
        calibrate.run_chunk(0, min(small, 8))  # first call: imports and caches, not timed
        times = []
        for n in (small, big):
            t0 = time.perf_counter()
            calibrate.run_chunk(0, n)
            times.append(time.perf_counter() - t0)
    per_run = max(0.0, (times[1] - times[0]) / (big - small)) if big > small else times[1] / big
    fixed = max(0.0, times[1] - per_run * big)

    def cost(n: int) -> float:
        return duration_ratio * (fixed + per_run * n)

    bounds = chunk_bounds(study.runs, chunk)
    rounds = [bounds[i : i + workers] for i in range(0, len(bounds), max(1, workers))]
    runs_s = sum(max(cost(b - a) for a, b in r) for r in rounds)
    return {
        "runs": study.runs,
        "chunk": chunk,
        "chunks": len(bounds),
        "workers": workers,
        "seconds_per_chunk": cost(chunk),
        "runs_seconds": runs_s,
        "after_seconds": cost(after_runs) if after_runs else 0.0,
        "calibrated_on": big,
    }


def format_estimate(est: dict[str, Any], where: str, *, elapsed: float, rest: float = 0.0) -> str:
    """The estimate as a line: the whole command, from what it has taken so far (``elapsed``: the
    start, the cluster, the calibration) to the runs, and ``rest`` (the table and the figures)."""

    def span(secs: float) -> str:
        return f"{secs / 3600:.2f} h" if secs >= 3600 else f"{secs / 60:.1f} min" if secs >= 120 else f"{secs:.1f} s"

    total = elapsed + est["runs_seconds"] + rest
    return (
        f"estimate: {est['runs']} runs in {est['chunks']} chunks of {est['chunk']}, {where}: "
        f"about {span(total)} in all ({span(elapsed)} so far, the runs {span(est['runs_seconds'])}, then {span(rest)}; "
        f"{est['seconds_per_chunk']:.2f} s a chunk per worker, timed here on one thread; "
        "workers slower or faster than this machine scale it)"
    )
