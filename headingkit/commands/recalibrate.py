"""``headingkit recalibrate``: fit a new calibration from recorded drives, show what a person needs to decide."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from headingkit.commands._console import Rows, print_fact, print_json, print_rows, print_warning, stdout
from headingkit.errors import CalibrationError, ConfigError, InputError
from headingkit.offline.models import FIELDS, OFFLINE_MODELS
from headingkit.outputs import check_output_file, replacing

if TYPE_CHECKING:  # the fits are imported when the command runs, so `headingkit --help` starts fast
    from headingkit.offline import RecalibrationResult

_FIELDS = ", ".join(FIELDS)


def _print(res: RecalibrationResult, *, written: Path | None, backup: Path | None, report: Path | None) -> None:
    cal = res.calibration
    stdout.print(f"[bold]headingkit recalibrate[/]: {res.selection}, {res.duration_s:.0f} s of data")
    table = Rows()
    table.add_row("model", f"{res.model} — {res.reason}")
    table.add_row("gravity", res.gravity_source)
    if res.earth is not None:
        e = res.earth
        wmm = f"H {e.field_strength_ut:.2f} µT, dip {e.dip_deg:.2f}°, declination {e.declination_deg:.2f}°"
        table.add_row("WMM", wmm)
    table.add_row("coverage", f"{cal.coverage:.0%} of directions, {res.azimuth_coverage:.0%} of headings")
    after = res.residual_after
    if res.residual_before:
        b = res.residual_before
        table.add_row(
            "residual",
            f"{b['rms_ut']:.3f} µT ({100 * b['relative']:.2f} % of H) with the current calibration → "
            f"{after['rms_ut']:.3f} µT ({100 * after['relative']:.2f} %)",
        )
    else:
        table.add_row("residual", f"{after['rms_ut']:.3f} µT ({100 * after['relative']:.2f} % of H)")
    table.add_row("expected heading error", f"{cal.expected_heading_error_deg:.3f}° (1σ, from the fit covariance)")
    table.add_row(
        "hard iron", "[" + ", ".join(f"{v:.3f}" for v in cal.hard_iron) + f"] µT (body), H {cal.field_strength:.3f} µT"
    )
    if res.change:
        c = res.change
        db = ", ".join(f"{v:+.3f}" for v in c["hard_iron_delta_ut"])
        table.add_row("change vs current", f"hard iron [{db}] µT ({100 * c['hard_iron_delta_rel']:.2f} % of H)")
        hc = c.get("heading_change") or {}
        if hc:
            table.add_row(
                "heading change",
                f"mean {hc['mean_deg']:+.2f}°, RMS {hc['rms_deg']:.2f}°, max {hc['max_abs_deg']:.2f}° (tilt heading)",
            )
    _yaw_rows(table, res)
    if res.heading_vs_reference:
        ref = res.heading_vs_reference
        old = f"{ref['old_rmse_deg']:.2f}° current → " if "old_rmse_deg" in ref else ""
        table.add_row("vs reference heading", f"RMSE {old}{ref['new_rmse_deg']:.2f}° new (tilt heading, per sample)")
    print_rows(table.rows)
    for w in res.warnings:
        print_warning(w)
    if written is not None:
        print_fact(f"wrote {written}" + (f" (previous kept as {backup})" if backup is not None else ""))
    else:
        print_fact("calibration not written (use --out FILE or --write)")
    if report is not None:
        print_fact(f"wrote {report}")


def _yaw_rows(table: Rows, res: RecalibrationResult) -> None:
    """Where the yaw came from, the mounting yaw, and the course − heading offsets."""
    table.add_row("yaw reference", res.yaw_reference)
    if res.mounting is not None:
        m = res.mounting
        state = "fitted: the calibration is for this mounting" if m.applied else "not applied (use --fit-mounting)"
        table.add_row(
            "mounting yaw",
            f"{m.yaw_deg:.2f}° ± {m.sigma_deg:.2f}° (change {m.change_deg:+.2f}°, {m.windows} windows; {state})",
        )
    elif res.mounting_note:
        table.add_row("mounting yaw", res.mounting_note)
    if res.course_offset:
        c = res.course_offset
        now = f"current {c['current_deg']:+.2f}° → " if "current_deg" in c else ""
        table.add_row("course − heading", f"{now}new {c['new_deg']:+.2f}° ± {c['new_sigma_deg']:.2f}° (GNSS fixes)")


def register(app: typer.Typer) -> None:
    """Add the ``recalibrate`` command."""

    @app.command("recalibrate")
    def recalibrate_command(
        logs: Annotated[list[Path], typer.Argument(help="MCAP recordings of one drive, or CAN logs (.asc/.blf/.log).")],
        vehicle: Annotated[Path, typer.Option(help="Vehicle config TOML.")],
        start: Annotated[
            str | None, typer.Option("--from", help="Start: s from the beginning (negative: from the end) or ISO time.")
        ] = None,
        end: Annotated[str | None, typer.Option("--to", help="End: s from the beginning or ISO time.")] = None,
        where: Annotated[
            str | None, typer.Option(help=f"Sample filter, e.g. 'speed_mps > 2 and not at_rest'. Fields: {_FIELDS}.")
        ] = None,
        model: Annotated[str, typer.Option(help=f"Model: {', '.join(OFFLINE_MODELS)}.")] = "auto",
        out: Annotated[Path | None, typer.Option(help="Write the new calibration to this (new) file.")] = None,
        write: Annotated[
            bool, typer.Option(help="Replace the vehicle's calibration file (atomically; the old one is kept).")
        ] = False,
        fit_mounting: Annotated[
            bool,
            typer.Option(
                "--fit-mounting",
                help="Fit the IMU's mounting yaw from GNSS course and speed too; with --write also replace the "
                "vehicle config's [mounting] (the old file is kept).",
            ),
        ] = False,
        report: Annotated[Path | None, typer.Option(help="Write a report PNG here.")] = None,
        force: Annotated[bool, typer.Option("--force", help="Replace existing --out / --report files.")] = False,
        json_out: Annotated[bool, typer.Option("--json", help="Print the result as JSON.")] = False,
    ) -> None:
        """Fit a new calibration from recorded data; --write replaces the vehicle's calibration file."""
        if out is not None and write:
            raise InputError("give --out FILE or --write, not both")
        if fit_mounting and out is not None:
            raise InputError(
                "--fit-mounting changes the vehicle config's [mounting] too: use it with --write (or alone to see "
                "the figures), not with --out"
            )
        if model not in OFFLINE_MODELS:
            raise InputError(f"--model {model!r}: use one of {', '.join(OFFLINE_MODELS)}")
        if out is not None:
            check_output_file(out, force=force, option="--out", suffixes=(".toml",))
        if report is not None:
            check_output_file(report, force=force, option="--report", suffixes=(".png",))
        from headingkit.calibration import Calibration
        from headingkit.config import load_config
        from headingkit.offline import load_drive, recalibrate, select_samples, write_calibration, write_report
        from headingkit.vehicle import write_mounting

        config = load_config(vehicle)
        current = None
        if config.calibration_path.exists():
            try:
                current = Calibration.load(config.calibration_path)
            except CalibrationError as err:
                raise ConfigError(f"{config.calibration_path}: {err}") from err
        drive = load_drive(logs, config)
        selected, text = select_samples(drive, start=start, end=end, where=where)
        res = recalibrate(selected, config, current, model=model, selection=text, fit_mounting=fit_mounting)
        if current is None:
            res.warnings.append(f"no current calibration ({config.calibration_path} does not exist)")
        written = backup = mounting_backup = None
        if out is not None:
            res.calibration.save(out)
            written = out
        elif write:
            if res.mounting is not None and res.mounting.applied:
                mounting_backup = write_mounting(config, res.mounting.rotation)  # validated before anything is written
            backup = write_calibration(res.calibration, config.calibration_path)
            written = config.calibration_path
        report_path = None
        if report is not None:
            with replacing(report) as tmp:
                write_report(tmp, res)
            report_path = report
        if json_out:
            payload = res.to_dict()
            payload["written"] = str(written) if written is not None else None
            payload["backup"] = str(backup) if backup is not None else None
            payload["mounting_written"] = mounting_backup is not None
            payload["config_backup"] = str(mounting_backup) if mounting_backup is not None else None
            payload["report"] = str(report_path) if report_path is not None else None
            print_json(payload)
            return
        _print(res, written=written, backup=backup, report=report_path)
        if mounting_backup is not None:
            print_fact(f"wrote [mounting] of {config.path} (previous kept as {mounting_backup})")
