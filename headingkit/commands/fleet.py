"""``headingkit fleet audit|recalibrate``: many vehicles' logs at once — a map over logs, a reduce per vehicle."""

from __future__ import annotations

import time
import tomllib
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from headingkit.commands._console import print_json, print_warning, stderr, stdout
from headingkit.errors import ConfigError, InputError
from headingkit.offline.models import ATTITUDE_SOURCES, OFFLINE_MODELS
from headingkit.outputs import check_output_dir

if TYPE_CHECKING:  # the fleet code is imported when a command runs, so `headingkit --help` starts fast
    from headingkit.config import VehicleConfig
    from headingkit.offline.fleet import FleetResult, FleetSettings

SourcesArg = Annotated[
    list[str],
    typer.Argument(help="Directories (searched recursively), globs or URLs (s3://, gs://, ...) of .mcap logs."),
]
OutOpt = Annotated[Path, typer.Option("--out", help="Output directory: created if missing, reused if it exists.")]
SchedulerOpt = Annotated[
    str, typer.Option(help="none (this process), local (a Dask LocalCluster) or tcp://HOST:PORT (a Dask scheduler).")
]
WorkersOpt = Annotated[int | None, typer.Option(help="Worker processes of --scheduler local (default: one per core).")]
SinceOpt = Annotated[str | None, typer.Option(help="Only logs that end at or after this UTC date/time (ISO 8601).")]
AttitudeOpt = Annotated[
    str | None, typer.Option(help=f"Attitude for the pooled samples: {', '.join(ATTITUDE_SOURCES)} (default filtered).")
]
JsonOpt = Annotated[bool, typer.Option("--json", help="Print summary.json on stdout as well.")]


def parse_since(text: str | None) -> int | None:
    """``--since`` as UNIX ns (a date alone is midnight UTC; a time without zone is UTC)."""
    if text is None:
        return None
    from headingkit.offline.select import utc_timestamp

    try:
        return round(utc_timestamp(text) * 1e9)
    except ValueError as err:
        example = "e.g. 2026-07-01 or 2026-07-01T08:00Z"
        raise InputError(f"--since {text!r}: not an ISO 8601 date or time ({example})") from err


def check_out_dir(out: Path) -> Path:
    """The output directory policy (:func:`headingkit.outputs.check_output_dir`), checked before any work: an
    existing path must be a directory, and the directory (or its nearest existing parent) writable."""
    return check_output_dir(out, option="--out", create=False)


def vehicle_configs(directory: Path) -> dict[str, VehicleConfig]:
    """The vehicle configs (``*.toml`` with a ``[vehicle]`` table) in ``directory``, by ``[vehicle] name``."""
    from headingkit.config import load_config

    if not directory.is_dir():
        raise InputError(f"--vehicles {directory}: not a directory")
    found: dict[str, VehicleConfig] = {}
    for path in sorted(directory.glob("*.toml")):
        try:
            is_vehicle = "vehicle" in tomllib.loads(path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
            is_vehicle = False
        if is_vehicle:
            config = load_config(path)
            if config.name in found:
                raise ConfigError(f"{path}: vehicle {config.name!r} is also configured in {found[config.name].path}")
            found[config.name] = config
    return found


def _run(sources: list[str], settings: FleetSettings, scheduler: str, workers: int | None, fit: bool) -> FleetResult:
    from headingkit.offline.fleet import expand_sources, run_fleet

    urls = expand_sources(sources)
    columns = (
        TextColumn("fleet"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("logs {task.fields[rate]}"),
        TimeElapsedColumn(),
    )
    start = time.perf_counter()
    with Progress(*columns, console=stderr, transient=True) as bar:
        task = bar.add_task("logs", total=len(urls), rate="")

        def progress(done: int, total: int, samples: int) -> None:
            dt = max(time.perf_counter() - start, 1e-9)
            bar.update(task, completed=done, rate=f"{done / dt:.1f}/s, {samples / dt / 1e3:.0f} k samples/s")

        return run_fleet(urls, settings, scheduler=scheduler, workers=workers, fit=fit, progress=progress)


def _print(result: FleetResult, out: Path) -> None:
    from headingkit.offline.fleet.summary import utc

    table = Table(title=f"headingkit fleet: {len(result.sources)} logs, {len(result.vehicles)} vehicles", box=None)
    for column in ("vehicle", "logs", "hours", "residual", "drift", "calibration age"):
        table.add_column(column, no_wrap=True)
    for name, rep in sorted(result.vehicles.items()):
        a = rep.audit
        level = f"{100 * a.levels[-1].level:.2f} %" if a.levels else "-"
        since = utc(a.drift.since_ns)
        drift = a.drift.state + (f" since {since[:10]}" if since else "")
        age = a.current.get("age_days")
        table.add_row(name, str(len(a.levels)), f"{a.hours:.1f}", level, drift, "-" if age is None else f"{age:.0f} d")
    stdout.print(table)
    stdout.print("  residual: RMS of |h|/H − 1 in the newest log, with the calibration that was live")
    for name, rep in sorted(result.vehicles.items()):
        if rep.fit is not None:
            stdout.print(f"  {name}: {_fit_text(rep.fit.to_dict())}")
    for record in result.unused:
        print_warning(f"{record.source}: {record.status}: {record.reason}")
    stdout.print(f"  wrote {out}")


def _fit_text(fit: dict[str, Any]) -> str:
    if not fit["ok"]:
        return f"no new calibration: {fit['refusal']['reason']} ({fit['refusal']['message']})"
    before = fit["residual_before"].get("relative")
    change = f"{100 * before:.2f} % → " if before is not None else ""
    after = 100 * fit["residual_after"]["relative"]
    return (
        f"new calibration ({fit['model']}, {fit['samples']} samples from {fit['logs']} logs): residual {change}"
        f"{after:.2f} % of H, expected heading error {fit['expected_heading_error_deg']:.2f}° (1σ)"
    )


def _write_back(result: FleetResult, configs: dict[str, VehicleConfig]) -> None:
    from headingkit.offline import write_calibration

    for name, rep in sorted(result.vehicles.items()):
        if rep.fit is None or rep.fit.calibration is None:
            continue
        if name not in configs:
            print_warning(f"{name}: no vehicle config in --vehicles: calibration not written back")
            continue
        backup = write_calibration(rep.fit.calibration, configs[name].calibration_path)
        kept = f" (previous kept as {backup})" if backup is not None else ""
        stdout.print(f"  {name}: wrote {configs[name].calibration_path}{kept}")


def _settings(model: str, attitude: str | None, since: str | None) -> FleetSettings:
    from headingkit.offline.fleet import FleetSettings

    return FleetSettings(model=model, attitude=attitude, since_ns=parse_since(since))


def _command(
    sources: list[str],
    out: Path,
    settings: FleetSettings,
    scheduler: str,
    workers: int | None,
    *,
    fit: bool,
    as_json: bool,
    configs: dict[str, VehicleConfig] | None = None,
) -> None:
    from headingkit.offline.fleet.engine import check_scheduler
    from headingkit.offline.fleet.output import fleet_summary, write_outputs

    check_scheduler(scheduler)
    result = _run(sources, settings, scheduler, workers, fit)
    command = "recalibrate" if fit else "audit"
    write_outputs(result, settings, out, command=command)
    if configs is not None:
        _write_back(result, configs)
    if as_json:
        print_json(fleet_summary(result, settings, command=command))
    else:
        _print(result, out)


def register(app: typer.Typer) -> None:
    """Add the ``fleet`` command group."""
    group = typer.Typer(
        help="Many vehicles' logs at once (on Dask): audit calibrations, refit them.", no_args_is_help=True
    )
    app.add_typer(group, name="fleet")

    @group.command("audit")
    def audit_command(
        sources: SourcesArg,
        out: OutOpt,
        scheduler: SchedulerOpt = "local",
        workers: WorkersOpt = None,
        since: SinceOpt = None,
        attitude: AttitudeOpt = None,
        json_out: JsonOpt = False,
    ) -> None:
        """Per vehicle: is the calibration still good, since when has it drifted (summary.json, residual.png)."""
        settings = _settings("auto", attitude, since)
        _command(sources, check_out_dir(out), settings, scheduler, workers, fit=False, as_json=json_out)

    @group.command("recalibrate")
    def recalibrate_command(
        sources: SourcesArg,
        out: OutOpt,
        scheduler: SchedulerOpt = "local",
        workers: WorkersOpt = None,
        since: SinceOpt = None,
        attitude: AttitudeOpt = None,
        json_out: JsonOpt = False,
        model: Annotated[str, typer.Option(help=f"Model: {', '.join(OFFLINE_MODELS)}.")] = "auto",
        write: Annotated[bool, typer.Option(help="Replace each vehicle's calibration file (old one kept).")] = False,
        vehicles: Annotated[Path | None, typer.Option(help="Directory of the vehicle configs (with --write).")] = None,
    ) -> None:
        """The audit, and per vehicle a new calibration from its recent driving (<vehicle>/calibration.toml)."""
        if write and vehicles is None:
            raise InputError("--write needs --vehicles DIR (the vehicle configs whose calibration files it replaces)")
        if vehicles is not None and not write:
            raise InputError("--vehicles DIR is used with --write only (without it no vehicle file is touched)")
        settings = _settings(model, attitude, since)
        configs = vehicle_configs(vehicles) if vehicles is not None else None
        _command(sources, check_out_dir(out), settings, scheduler, workers, fit=True, as_json=json_out, configs=configs)

    @group.command("demo")
    def demo_command(
        out: Annotated[Path, typer.Option("--out", help="New (or empty) directory for the demo fleet.")],
        vehicles: Annotated[int, typer.Option(min=1, max=50, help="Simulated vans (the second one drifts).")] = 3,
        logs: Annotated[int, typer.Option(min=1, max=1000, help="Logs per van, one per simulated day.")] = 6,
        duration: Annotated[float, typer.Option(min=10.0, max=7200.0, help="Length of each log, s.")] = 120.0,
    ) -> None:
        """Write a simulated fleet to try the fleet commands on: configs/ and logs/<van>/ (one van drifts)."""
        from headingkit.offline.fleet.demo import DemoVehicle, make_demo_fleet

        if out.exists() and (not out.is_dir() or any(out.iterdir())):
            raise InputError(f"--out {out}: exists and is not an empty directory")
        check_out_dir(out)
        vans = [
            DemoVehicle(name=f"van-{k + 1}", errors_seed=k, drift_from_log=logs // 2 if k == 1 else None)
            for k in range(vehicles)
        ]
        with stderr.status("simulating and recording the demo fleet ..."):
            fleet = make_demo_fleet(out, vans, logs_per_vehicle=logs, duration_s=duration)
        drifting = f" ({vans[1].name} drifts from its log {logs // 2 + 1})" if vehicles > 1 else ""
        stdout.print(
            f"  wrote {len(fleet.all_logs)} logs of {len(vans)} vans{drifting} to {out / 'logs'}, "
            f"their configs to {out / 'configs'}"
        )
        stdout.print(f"  try: headingkit fleet recalibrate {out / 'logs'} --out {out / 'report'}")
