"""What the fleet commands write into their output directory, and nothing else there:

* ``summary.json`` — the run (sources, logs read / truncated / unreadable / skipped, scheduler, timing, settings) and
  per vehicle the audit (logs, hours, residual per log and its trend, the drift flag with the test used, the
  calibration live now and its age, the calibration changes) and, from ``recalibrate``, the fit;
* ``<vehicle>/residual.png`` — the residual level of every log over calendar time, thresholds, the drift, the
  calibration changes and (after ``recalibrate``) the new calibration's residual;
* ``<vehicle>/calibration.toml`` — the new calibration (``recalibrate``), in the format ``headingkit calibrate``
  writes, with the fit's context in its ``[fit]`` table.

Every file is written to a temporary name in its directory and renamed over the old one, so a reader never sees a
half-written file and an interrupted run leaves the previous one intact.
"""

from __future__ import annotations

import datetime as _dt
import json
from dataclasses import asdict
from pathlib import Path
from typing import IO, Any

import numpy as np
import tomli_w

from headingkit.offline.fleet.engine import FleetResult, VehicleReport
from headingkit.offline.fleet.fit import VehicleFit
from headingkit.offline.fleet.settings import FleetSettings
from headingkit.offline.fleet.summary import utc
from headingkit.outputs import check_output_dir, replacing, write_bytes

__all__ = ["SUMMARY_NAME", "fleet_summary", "plot_residual", "write_outputs"]

SUMMARY_NAME = "summary.json"
RESIDUAL_PLOT = "residual.png"
CALIBRATION_NAME = "calibration.toml"


def _finite(obj: Any) -> Any:
    """Strict JSON: NaN/inf → None, numpy → Python, recursively."""
    if isinstance(obj, dict):
        return {str(k): _finite(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_finite(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _finite(obj.tolist())
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not np.isfinite(obj):
        return None
    return obj


def _vehicle_entry(report: VehicleReport) -> dict[str, Any]:
    entry = report.audit.to_dict()
    if report.fit is not None:
        entry["fit"] = report.fit.to_dict()
    return entry


def fleet_summary(result: FleetResult, settings: FleetSettings, *, command: str) -> dict[str, Any]:
    """The ``summary.json`` document (JSON-ready, NaN as null)."""
    statuses = [r.status for v in result.vehicles.values() for r in v.summary.logs] + [r.status for r in result.unused]
    run_s = float(result.timing.get("run_s", 0.0))
    logs = len(result.sources)
    doc = {
        "command": f"fleet {command}",
        "generated_utc": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds").replace("+00:00", "Z"),
        "sources": logs,
        "logs": {
            "read": statuses.count("ok") + statuses.count("truncated"),
            "truncated": statuses.count("truncated"),
            "unreadable": [{"source": r.source, "reason": r.reason} for r in result.unused if r.status == "unreadable"],
            "skipped": [{"source": r.source, "reason": r.reason} for r in result.unused if r.status == "skipped"],
        },
        "run": {
            "scheduler": result.scheduler,
            "workers": result.workers,
            **result.timing,
            "logs_per_s": logs / run_s if run_s > 0 else None,
            "samples_per_s": result.samples / run_s if run_s > 0 else None,
        },
        "settings": asdict(settings),
        "vehicles": {name: _vehicle_entry(rep) for name, rep in sorted(result.vehicles.items())},
    }
    return _finite(doc)


# ------------------------------------------------------------------------------------------------ files
def calibration_file(fit: VehicleFit) -> str:
    """``<vehicle>/calibration.toml``: the ``[calibration]`` table ``headingkit calibrate`` writes, and in its
    ``[fit.fleet]`` table what the fleet fit was made from and how it did (residual before and after, % of H and µT)."""
    cal = fit.calibration
    if cal is None or fit.result is None:
        raise ValueError(f"{fit.vehicle}: no new calibration to write")
    before, after = fit.result["residual_before"], fit.result["residual_after"]
    fleet = {
        "vehicle": fit.vehicle,
        "model": fit.result["model"],
        "choice": fit.choice,
        "logs": fit.logs,
        "samples": fit.samples,
        "since_utc": utc(fit.since_ns) or "",
        "residual_before_rms_ut": before.get("rms_ut", float("nan")),
        "residual_before_relative": before.get("relative", float("nan")),
        "residual_after_rms_ut": after["rms_ut"],
        "residual_after_relative": after["relative"],
        "expected_heading_error_deg": cal.expected_heading_error_deg,
    }
    fleet = {k: v for k, v in fleet.items() if not (isinstance(v, float) and not np.isfinite(v))}
    return tomli_w.dumps({"calibration": cal.to_dict(), "fit": {**cal.fit_info(), "fleet": fleet}})


def write_outputs(result: FleetResult, settings: FleetSettings, directory: Path, *, command: str) -> list[Path]:
    """Write ``summary.json`` and each vehicle's files into ``directory`` under the output policy
    (:mod:`headingkit.outputs`: the directory created or reused, each file through a temporary file and a rename,
    nothing else in it touched); returns the paths."""
    check_output_dir(directory)
    written = []
    for name, report in sorted(result.vehicles.items()):
        vdir = directory / name
        vdir.mkdir(exist_ok=True)
        if report.fit is not None and report.fit.calibration is not None:
            written.append(write_bytes(vdir / CALIBRATION_NAME, calibration_file(report.fit).encode("utf-8")))
        with replacing(vdir / RESIDUAL_PLOT) as tmp, tmp.open("wb") as fh:
            plot_residual(report, settings, fh)
        written.append(vdir / RESIDUAL_PLOT)
    doc = fleet_summary(result, settings, command=command)
    text = json.dumps(doc, indent=2, sort_keys=True, allow_nan=False) + "\n"
    written.append(write_bytes(directory / SUMMARY_NAME, text.encode("utf-8")))
    return written


# ------------------------------------------------------------------------------------------------ plot
def _dates(t_ns: list[int]) -> list[float]:
    """Matplotlib date numbers (days) of UNIX times in ns."""
    from matplotlib.dates import date2num

    return [float(date2num(_dt.datetime.fromtimestamp(t / 1e9, _dt.UTC))) for t in t_ns]


def plot_residual(report: VehicleReport, settings: FleetSettings, out: IO[bytes]) -> None:
    """Draw the residual level of every log over calendar time as a PNG into ``out``."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.ticker import FuncFormatter

    audit = report.audit
    levels = [v for v in audit.levels if np.isfinite(v.level)]
    fig = Figure(figsize=(11, 5.5))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    when = _dates([v.start_ns for v in levels])
    y = np.array([100.0 * v.level for v in levels])
    drifted = np.array([v.drifted for v in levels], dtype=bool)
    truncated = np.array([v.status == "truncated" for v in levels], dtype=bool)
    for mask, colour, label in ((~drifted, "tab:blue", "log"), (drifted, "tab:red", "log above threshold")):
        full, cut = mask & ~truncated, mask & truncated
        if full.any():
            ax.plot([w for w, m in zip(when, full, strict=True) if m], y[full], "o", color=colour, label=label)
        if cut.any():
            ax.plot(
                [w for w, m in zip(when, cut, strict=True) if m],
                y[cut],
                "o",
                mfc="none",
                color=colour,
                label=f"{label} (truncated file)",
            )
    if levels:
        ax.step(
            when,
            [100.0 * v.threshold for v in levels],
            where="post",
            color="black",
            ls="--",
            lw=1,
            label="drift threshold",
        )
    drift = audit.drift
    if drift.since_ns is not None and levels:
        end = _dates([levels[-1].end_ns])[0]
        ax.axvspan(_dates([drift.since_ns])[0], end, color="tab:red", alpha=0.1, label=f"{drift.state} since")
    for change in audit.changes:
        ax.axvline(_dates([change.t_ns])[0], color="tab:green", lw=1.2, ls=":")
        ax.annotate(
            f"recalibration ({change.kind})",
            (_dates([change.t_ns])[0], 1.0),
            xycoords=("data", "axes fraction"),
            rotation=90,
            va="top",
            ha="right",
            fontsize=8,
            color="tab:green",
        )
    fit = report.fit
    if fit is not None and fit.result is not None and levels:
        after = 100.0 * float(fit.result["residual_after"].get("relative", np.nan))
        start = _dates([fit.since_ns])[0] if fit.since_ns is not None else when[0]
        ax.hlines(
            after,
            start,
            _dates([levels[-1].end_ns])[0],
            color="tab:purple",
            lw=2.5,
            label=f"new calibration on the pooled samples ({after:.2f} %)",
        )
    ax.xaxis_date()
    ax.set_yscale("log")
    plain = FuncFormatter(lambda v, _pos: f"{v:g}")
    ax.yaxis.set_major_formatter(plain)
    ax.yaxis.set_minor_formatter(plain)
    ax.set_ylabel("residual level: RMS of |h|/H − 1 [% of H]")
    ax.set_xlabel("log start (UTC)")
    ax.grid(alpha=0.3, which="both")
    state = {"ok": "no drift", "suspect": "drift suspected", "drifted": "DRIFT"}[drift.state]
    since = f" since {utc(drift.since_ns)}" if drift.since_ns is not None else ""
    ax.set_title(f"{audit.vehicle}: {len(audit.levels)} logs, {audit.hours:.1f} h — {state}{since}")
    ax.legend(fontsize=8, loc="upper left")
    fig.autofmt_xdate()
    fig.tight_layout()
    fig.savefig(out, format="png", dpi=90)
