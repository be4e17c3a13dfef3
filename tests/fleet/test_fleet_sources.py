"""Must-show: the URL path. Logs on an fsspec memory filesystem (no network) give the same results as the same files
read from disk; globs and directories expand as documented."""

from __future__ import annotations

from pathlib import Path

import fsspec
import pytest
from fleet_helpers import Fleet

from headingkit.errors import InputError, SourceError
from headingkit.offline.fleet import FleetSettings, expand_sources, run_fleet, summarize_log


@pytest.fixture
def memory_logs(fleet: Fleet) -> list[str]:
    """van-b's logs copied to memory://fleet/van-b/ (removed afterwards)."""
    fs = fsspec.filesystem("memory")
    urls = []
    for path in fleet.demo.logs["van-b"]:
        url = f"memory:///fleet/van-b/{path.name}"  # the canonical form fsspec lists them in
        with fs.open(url, "wb") as fh:
            fh.write(path.read_bytes())
        urls.append(url)
    yield urls
    fs.rm("memory://fleet", recursive=True)


def test_memory_urls_give_the_same_results_as_local_files(fleet: Fleet, memory_logs: list[str]) -> None:
    assert expand_sources(["memory://fleet/"]) == sorted(memory_logs)
    assert expand_sources(["memory://fleet/van-b/*.mcap"]) == sorted(memory_logs)
    settings = FleetSettings()
    remote = run_fleet(expand_sources(["memory://fleet/"]), settings, fit=True).vehicles["van-b"]
    local = run_fleet([str(p) for p in fleet.demo.logs["van-b"]], settings, fit=True).vehicles["van-b"]
    assert [r.source for r in remote.summary.logs] == sorted(memory_logs)
    assert remote.audit.drift.state == local.audit.drift.state == "drifted"
    assert [v.level for v in remote.audit.levels] == [v.level for v in local.audit.levels]
    assert remote.fit is not None and local.fit is not None
    assert remote.fit.result == local.fit.result | {"calibration": remote.fit.result["calibration"]}
    assert (remote.fit.calibration.hard_iron == local.fit.calibration.hard_iron).all()


def test_local_sources_expand_recursively(fleet: Fleet) -> None:
    found = expand_sources([str(fleet.logs_dir)])
    assert len(found) == 3 * 6 + 1 and str(fleet.broken) in found  # every .mcap below, the garbage one too
    assert expand_sources([str(fleet.logs_dir / "van-a" / "*.mcap")]) == sorted(map(str, fleet.demo.logs["van-a"]))
    assert expand_sources([str(fleet.logs_dir), str(fleet.demo.logs["van-a"][0])]) == found  # each file once


def test_bad_sources_are_named(tmp_path: Path) -> None:
    with pytest.raises(SourceError, match="nowhere"):
        expand_sources([str(tmp_path / "nowhere")])
    with pytest.raises(InputError, match=r"no \.mcap recordings"):
        expand_sources([str(tmp_path)])
    with pytest.raises(InputError, match="nosuchproto"):
        expand_sources(["nosuchproto://bucket/logs"])
    gone = summarize_log("memory://fleet/none-here.mcap")  # a log that vanished: listed, not fatal
    assert gone.record.status == "unreadable" and "memory://fleet/none-here.mcap" in gone.record.reason
