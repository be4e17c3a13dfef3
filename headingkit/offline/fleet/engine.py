"""Running the fleet: a map over logs (:func:`summarize_log`), a keyed tree reduction per vehicle
(:func:`merge_vehicle`), then per vehicle the audit and, for ``recalibrate``, the fit.

Schedulers:

* ``"none"`` — in this process, one log after another: the plain reference path (no Dask needed).
* ``"local"`` — a Dask ``LocalCluster`` of ``workers`` processes on this machine, started and closed here.
* ``"tcp://HOST:PORT"`` — an existing Dask scheduler (``dask scheduler`` + ``dask worker``, dask-kubernetes,
  dask-jobqueue, a managed service): the workers must have headingkit installed and reach the log URLs.

The same functions run either way, and the merge is exactly associative and commutative, so every scheduler and
worker count gives the same per-vehicle results. With Dask the summaries stay on the workers: the merges run
there as pairs become ready and only the per-vehicle reports (records, audit, fit — no samples) come back.
"""

from __future__ import annotations

import contextlib
import logging
import os
import resource
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

from headingkit.errors import ConfigError, SourceError
from headingkit.offline.fleet.audit import VehicleAudit, audit_vehicle
from headingkit.offline.fleet.extra import require
from headingkit.offline.fleet.fit import VehicleFit, fit_vehicle
from headingkit.offline.fleet.read import summarize_log
from headingkit.offline.fleet.settings import FleetSettings
from headingkit.offline.fleet.summary import LogRecord, LogSummary, VehicleSummary, merge_vehicle

__all__ = ["SCHEDULERS", "FleetResult", "VehicleReport", "assess_vehicle", "check_scheduler", "run_fleet"]

SCHEDULERS: tuple[str, ...] = ("none", "local", "tcp://HOST:PORT")
"""What ``--scheduler`` accepts."""

Progress = Callable[[int, int, int], None]
"""``progress(logs_done, logs_total, samples_read)``."""

CONNECT_TIMEOUT_S = 20.0
"""How long to wait for a remote scheduler, s."""


@dataclass(frozen=True, slots=True)
class VehicleReport:
    """Per vehicle: its records (no samples), the audit and, when asked, the fit."""

    summary: VehicleSummary
    audit: VehicleAudit
    fit: VehicleFit | None


@dataclass(slots=True)
class FleetResult:
    """Everything a fleet run found: per-vehicle reports, the logs that could not be used, and how it ran."""

    sources: list[str]
    vehicles: dict[str, VehicleReport]
    unused: list[LogRecord]
    scheduler: str
    workers: int
    timing: dict[str, Any] = field(default_factory=dict)

    @property
    def samples(self) -> int:
        """IMU samples read."""
        return sum(r.n_samples for v in self.vehicles.values() for r in v.summary.logs)


def check_scheduler(scheduler: str) -> str:
    """``scheduler`` when it is one of :data:`SCHEDULERS`.

    Raises:
        ConfigError: anything else.
    """
    if scheduler in ("none", "local") or (scheduler.startswith("tcp://") and len(scheduler) > len("tcp://")):
        return scheduler
    raise ConfigError(f"--scheduler {scheduler!r}: use none, local or tcp://HOST:PORT")


def assess_vehicle(summary: VehicleSummary | LogSummary, settings: FleetSettings, fit: bool) -> VehicleReport:
    """Audit one vehicle and, with ``fit``, fit its new calibration (runs where its summary is)."""
    merged = summary if isinstance(summary, VehicleSummary) else VehicleSummary.of(summary)
    audit = audit_vehicle(merged, settings)
    result = fit_vehicle(merged, audit, settings) if fit else None
    return VehicleReport(merged.without_pool(), audit, result)


def _route(summary: LogSummary) -> tuple[str | None, int]:
    """The key of a log's summary (its vehicle; None when it could not be used) and its sample count."""
    return summary.vehicle, summary.record.n_samples


def _tree(items: list[Any], combine: Callable[[Any, Any], Any]) -> Any:
    """Pairwise reduction, level by level (any grouping gives the same result: the merge is associative)."""
    while len(items) > 1:
        items = [combine(items[i], items[i + 1]) if i + 1 < len(items) else items[i] for i in range(0, len(items), 2)]
    return items[0]


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def _warm_up() -> None:
    """Import what the tasks use, so that a worker's first log is not charged with the imports."""
    import headingkit.offline.fleet.engine  # noqa: F401  - the task functions and everything they import


def _run_inline(sources: Sequence[str], s: FleetSettings, fit: bool, progress: Progress) -> FleetResult:
    t0, cpu0 = time.perf_counter(), _cpu_s()
    groups: dict[str, list[LogSummary]] = {}
    unused: list[LogRecord] = []
    samples = 0
    for i, source in enumerate(sources):
        summary = summarize_log(source, s)
        samples += summary.record.n_samples
        if summary.vehicle is None:
            unused.append(summary.record)
        else:
            groups.setdefault(summary.vehicle, []).append(summary)
        progress(i + 1, len(sources), samples)
    reports = {v: assess_vehicle(_tree(list(items), merge_vehicle), s, fit) for v, items in sorted(groups.items())}
    timing = {"run_s": time.perf_counter() - t0, "cpu_s": _cpu_s() - cpu0, "peak_rss_mb": [_peak_rss_mb()]}
    return FleetResult(list(sources), reports, unused, "none", 1, timing)


@contextlib.contextmanager
def _dask_client(scheduler: str, workers: int | None) -> Iterator[Any]:
    dask = require("dask")
    distributed = require("distributed")
    with contextlib.ExitStack() as stack:
        if scheduler == "local":
            n = workers if workers is not None else max(1, len(os.sched_getaffinity(0)))
            # Dask's workers trim the C heap on every free above 64 kB by default (MALLOC_TRIM_THRESHOLD_): with a
            # log's arrays of tens of MB that cost 4.7x the page faults and ~40 % more CPU per log here (measured);
            # the heap's own threshold keeps a worker's memory as flat (benchmarks/bench_fleet.py).
            stack.enter_context(dask.config.set({"distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None}))
            cluster = stack.enter_context(
                distributed.LocalCluster(
                    n_workers=n,
                    threads_per_worker=1,
                    processes=True,
                    dashboard_address=None,
                    silence_logs=logging.ERROR,
                )
            )
            yield stack.enter_context(distributed.Client(cluster))
            return
        try:
            client = distributed.Client(scheduler, timeout=f"{CONNECT_TIMEOUT_S:g}s")
        except (OSError, TimeoutError) as err:
            raise SourceError(f"cannot reach the Dask scheduler at {scheduler}: {err}") from err
        yield stack.enter_context(client)


def _run_dask(client: Any, sources: Sequence[str], s: FleetSettings, fit: bool, progress: Progress) -> FleetResult:
    distributed = require("distributed")
    t0, cpu0 = time.perf_counter(), sum(client.run(_cpu_s).values())
    summaries = client.map(summarize_log, list(sources), settings=s, pure=False)
    routes = client.map(_route, summaries, pure=False)
    index = {route.key: i for i, route in enumerate(routes)}
    keys: list[str | None] = [None] * len(sources)
    samples = 0
    for done, (route, (vehicle, n)) in enumerate(distributed.as_completed(routes, with_results=True), start=1):
        keys[index[route.key]] = vehicle
        samples += n
        progress(done, len(sources), samples)
    groups: dict[str, list[Any]] = {}
    for key, summary in zip(keys, summaries, strict=True):
        if key is not None:
            groups.setdefault(key, []).append(summary)
    unused = [x.record for x in client.gather([x for x, k in zip(summaries, keys, strict=True) if k is None])]
    del routes  # the merges hold what they need: summaries are released on the workers as they are merged
    merged = {
        v: _tree(items, lambda a, b: client.submit(merge_vehicle, a, b, pure=False)) for v, items in groups.items()
    }
    del summaries, groups
    pending = {v: client.submit(assess_vehicle, m, s, fit, pure=False) for v, m in sorted(merged.items())}
    reports = dict(zip(pending, client.gather(list(pending.values())), strict=True))
    rss = client.run(_peak_rss_mb)
    timing = {
        "run_s": time.perf_counter() - t0,
        "cpu_s": sum(client.run(_cpu_s).values()) - cpu0,
        "peak_rss_mb": [rss[w] for w in sorted(rss)],
    }
    return FleetResult(list(sources), reports, unused, "", len(rss), timing)


def run_fleet(
    sources: Sequence[str],
    settings: FleetSettings | None = None,
    *,
    scheduler: str = "none",
    workers: int | None = None,
    fit: bool = False,
    progress: Progress | None = None,
) -> FleetResult:
    """Summarise, merge per vehicle, audit (and with ``fit`` recalibrate) the logs at ``sources`` (expanded URLs).

    ``timing``: ``run_s`` (from the first log to the last report), ``startup_s`` (starting or reaching the cluster
    and importing headingkit on its workers), ``shutdown_s``, ``cpu_s`` (of every worker), ``peak_rss_mb`` (per worker
    process; with ``"none"`` this process).

    Raises:
        ConfigError: a bad scheduler or worker count, or the ``fleet`` extra missing for a Dask scheduler.
        SourceError: a remote scheduler that cannot be reached.
    """
    s = settings if settings is not None else FleetSettings()
    report: Progress = progress if progress is not None else (lambda done, total, samples: None)
    check_scheduler(scheduler)
    if workers is not None and not 1 <= workers <= 1024:
        raise ConfigError(f"--workers (={workers}) must be in [1, 1024]")
    if scheduler == "none":
        result = _run_inline(sources, s, fit, report)
        result.timing.update(startup_s=0.0, shutdown_s=0.0)
        return result
    t0 = time.perf_counter()
    with _dask_client(scheduler, workers) as client:
        client.run(_warm_up)
        startup = time.perf_counter() - t0
        result = _run_dask(client, sources, s, fit, report)
        t1 = time.perf_counter()
    result.scheduler = scheduler
    result.timing.update(startup_s=startup, shutdown_s=time.perf_counter() - t1)
    return result
