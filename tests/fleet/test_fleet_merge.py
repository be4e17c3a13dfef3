"""Must-show: the per-vehicle reduce is associative and commutative — any grouping and order of a vehicle's log
summaries merges to the same summary, bit for bit (property test); and the pool stays bounded."""

from __future__ import annotations

from functools import reduce

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from headingkit.offline.fleet.pool import POOL_DTYPE, SamplePool, log_hash, merge_pools, pool_samples
from headingkit.offline.fleet.summary import LogRecord, LogSummary, ResidualSeries, VehicleSummary, merge_vehicle

BANDS, SECTORS, CAPACITY = 2, 8, 5  # a small grid, so that logs compete for bins and the choice matters


def _log(seed: int, k: int) -> LogSummary:
    """A synthetic log summary: random attitude and field samples (one per 0.2 s) starting on day ``k``."""
    rng = np.random.default_rng([seed, k])
    n = int(rng.integers(1, 60))
    start = 1_783_000_000_000_000_000 + k * 86_400_000_000_000 + int(rng.integers(0, 10**9))
    t_ns = start + np.arange(n, dtype=np.int64) * 200_000_000
    heading = rng.uniform(0.0, 360.0, n)
    attitude = (rng.normal(0.0, 3.0, n), rng.normal(0.0, 3.0, n), heading, heading + 4.0)
    pool = pool_samples(
        t_ns,
        rng.normal(size=(n, 3)),
        rng.normal(size=(n, 3)),
        rng.normal(30.0, 10.0, size=(n, 3)),
        attitude,
        rng.uniform(0.0, 20.0, n),
        log=log_hash(f"van@{start}"),
        log_start_ns=start,
        dip_deg=60.0,
        bands=BANDS,
        sectors=SECTORS,
        capacity=CAPACITY,
    )
    residual = ResidualSeries(t_ns[:1], np.array([n]), rng.normal(size=1), rng.uniform(size=1))
    record = LogRecord(
        f"s3://fleet/van/{k:03d}.mcap",
        "ok",
        vehicle="van",
        start_ns=start,
        end_ns=int(t_ns[-1]),
        n_samples=n,
        residual=residual,
    )
    return LogSummary(record, pool)


def _tree(items: list[VehicleSummary], splits: list[int]) -> VehicleSummary:
    """Merge ``items`` along a random binary tree (``splits`` chooses where each group is cut)."""
    if len(items) == 1:
        return items[0]
    cut = 1 + splits[len(items) % len(splits)] % (len(items) - 1) if splits else len(items) // 2
    return merge_vehicle(_tree(items[:cut], splits[1:]), _tree(items[cut:], splits[1:]))


@given(
    seed=st.integers(0, 2**32 - 1),
    n_logs=st.integers(1, 9),
    order=st.randoms(use_true_random=False),
    splits=st.lists(st.integers(0, 100), min_size=1, max_size=12),
)
def test_merge_is_associative_and_commutative(seed: int, n_logs: int, order, splits: list[int]) -> None:  # type: ignore[no-untyped-def]
    logs = [VehicleSummary.of(_log(seed, k)) for k in range(n_logs)]
    reference = reduce(merge_vehicle, logs)  # left fold in log order
    shuffled = list(logs)
    order.shuffle(shuffled)
    other = _tree(shuffled, splits)  # another order, another grouping
    assert other.logs == reference.logs
    assert other.pool == reference.pool  # every byte of every pooled sample
    # merging a log twice (the same file reached by two sources) changes nothing
    assert merge_vehicle(reference, logs[0]) == reference


@given(seed=st.integers(0, 2**32 - 1), n_logs=st.integers(2, 12))
def test_pool_is_bounded_and_prefers_the_newest_logs(seed: int, n_logs: int) -> None:
    pools = [_log(seed, k).pool for k in range(n_logs)]
    merged = reduce(merge_pools, pools)
    counts = np.bincount(merged.rows["bin"], minlength=BANDS * SECTORS)
    assert counts.max() <= CAPACITY and len(merged) <= BANDS * SECTORS * CAPACITY
    everything = np.concatenate([p.rows for p in pools])
    for b in np.unique(everything["bin"]):
        offered = everything[everything["bin"] == b]
        kept = merged.rows[merged.rows["bin"] == b]
        assert kept.size == min(CAPACITY, offered.size)
        # nothing offered to the bin from a newer log than the oldest kept one was left out
        newer = offered[offered["log_start_ns"] > kept["log_start_ns"].min()]
        assert np.isin(newer["t_ns"], kept["t_ns"]).all()


def test_merge_refuses_other_vehicles_and_capacities() -> None:
    import pytest

    from headingkit.errors import InputError

    a = VehicleSummary.of(_log(1, 0))
    b = VehicleSummary("other-van", a.logs, a.pool)
    with pytest.raises(InputError, match="other-van"):
        merge_vehicle(a, b)
    with pytest.raises(InputError, match="capacity"):
        merge_pools(a.pool, SamplePool(np.zeros(0, dtype=POOL_DTYPE), CAPACITY + 1))
