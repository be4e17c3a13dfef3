"""``headingkit calibrate``: fit a magnetometer calibration from a CSV of samples (or a simulated demo)."""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

from headingkit.calibration.models import FIT_MODELS
from headingkit.commands._console import Rows, print_fact, print_json, print_rows, print_warning, stderr, stdout
from headingkit.errors import ConfigError, InputError
from headingkit.outputs import check_output_file, replacing

if TYPE_CHECKING:
    from headingkit.calibration import Calibration
    from headingkit.conventions import (
        FloatArray,  # the fit (scipy) is imported when the command runs, so `headingkit --help` starts fast
    )

#: µT per unit of each field unit label (as :data:`headingkit.conventions.MAG_UNITS_UT`, spelled out here so that
#: ``headingkit --help`` imports no numpy); ``raw`` (sensor counts) has none.
UNIT_IN_UT: dict[str, float | None] = {"uT": 1.0, "nT": 1e-3, "G": 100.0, "mG": 0.1, "T": 1e6, "raw": None}

#: Plausible earth-field strength per unit label (10–100 µT, the Earth's field in that unit); ``raw`` skips the check.
PLAUSIBLE_FIELD: dict[str, tuple[float, ...]] = {
    u: (() if f is None else (10.0 / f, 100.0 / f)) for u, f in UNIT_IN_UT.items()
}

OPTIONAL_COLUMNS: dict[str, tuple[str, ...]] = {
    "acc": ("ax", "ay", "az"),
    "gyr": ("gx", "gy", "gz"),
    "t": ("t",),
    "position": ("lat", "lon"),
    "course": ("cog_deg", "sog_mps"),
}
"""Optional column groups of the input CSV: accelerometer (m/s²), gyro (rad/s), time (s), GNSS position (deg) and
GNSS course/speed over ground (deg from true north, m/s) — each all or none."""


@dataclass(frozen=True, slots=True)
class CalibrationSamples:
    """The columns of an input CSV: ``mag`` (N, 3) and each optional group (None when absent)."""

    mag: FloatArray
    acc: FloatArray | None = None
    gyr: FloatArray | None = None
    t: FloatArray | None = None
    position: FloatArray | None = None
    course: FloatArray | None = None


DEMO_LOCATION = (48.137, 11.575)
"""Demo location (lat, lon deg): Munich."""
DEMO_YEAR = 2026.0
"""Fixed decimal year of the demo field, for determinism."""


def read_samples_csv(path: Path) -> CalibrationSamples:
    """Read ``mx,my,mz`` and the optional groups of :data:`OPTIONAL_COLUMNS` from a CSV with a header row.

    Empty cells and ``nan``/``inf`` become non-finite values (dropped and counted by the fit; between GNSS fixes
    the GNSS columns are empty); text that is not a number, a missing column, a group given in part or a row of
    the wrong length is an :class:`InputError` naming file and line.
    """
    import numpy as np

    try:
        text = path.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as err:
        raise InputError(f"{path}: cannot read: {err}") from err
    if not text.strip():
        raise InputError(f"{path}: empty file (expected a header with mx,my,mz)")
    reader = csv.reader(io.StringIO(text))
    try:
        header = [h.strip().lower() for h in next(reader)]
    except (StopIteration, csv.Error) as err:
        raise InputError(f"{path}: malformed CSV header: {err}") from err
    missing = [c for c in ("mx", "my", "mz") if c not in header]
    if missing:
        raise InputError(f"{path}: header {','.join(header)!r} lacks column(s) {', '.join(missing)}")
    want = ["mx", "my", "mz"]
    groups: dict[str, slice] = {}
    for name, cols in OPTIONAL_COLUMNS.items():
        present = [c for c in cols if c in header]
        if present and len(present) < len(cols):
            lacking = ", ".join(c for c in cols if c not in header)
            raise InputError(f"{path}: header has {', '.join(present)} but not {lacking} (give all of them or none)")
        if present:
            groups[name] = slice(len(want), len(want) + len(cols))
            want += list(cols)
    idx = [header.index(c) for c in want]
    rows: list[list[float]] = []
    try:
        for line_no, row in enumerate(reader, start=2):
            if not row or all(not cell.strip() for cell in row):
                continue
            if len(row) != len(header):
                raise InputError(f"{path}:{line_no}: {len(row)} fields, header has {len(header)}")
            values = []
            for i in idx:
                cell = row[i].strip()
                try:
                    values.append(float(cell) if cell else float("nan"))
                except ValueError as err:
                    raise InputError(f"{path}:{line_no}: column {header[i]!r} value {cell!r} is not a number") from err
            rows.append(values)
    except csv.Error as err:
        raise InputError(f"{path}: malformed CSV: {err}") from err
    if not rows:
        raise InputError(f"{path}: no data rows after the header")
    data = np.array(rows, dtype=float)
    parts = {name: (data[:, sl] if name != "t" else data[:, sl.start]) for name, sl in groups.items()}
    return CalibrationSamples(mag=data[:, :3], **parts)


def reference_field(
    units: str,
    field_strength: float | None,
    dip_deg: float | None,
    location: tuple[float, float] | None,
    source: str,
) -> tuple[float | None, float | None, dict[str, Any]]:
    """``(H, dip, info)``: the WMM field at ``location`` (lat, lon deg) converted to the input's unit, where not
    given explicitly. With ``raw`` counts only the dip is taken (the fit then scales ``H`` from the data)."""
    if location is None:
        return field_strength, dip_deg, {}
    from headingkit.fusion.wmm import earth_field

    field = earth_field(*location)
    per_ut = UNIT_IN_UT[units]
    info = {"wmm": f"H {field.field_strength_ut:.2f} µT, dip {field.dip_deg:.2f}° at {location[0]:.5g}, "
            f"{location[1]:.5g} ({source})"}  # fmt: skip
    if per_ut is None:
        info["wmm"] += "; raw counts: the dip only"
    elif field_strength is None:
        field_strength = field.field_strength_ut / per_ut
        if units != "uT":
            info["wmm"] += f" = {field_strength:.6g} {units}"
    return field_strength, (field.dip_deg if dip_deg is None else dip_deg), info


def _location(
    samples: CalibrationSamples | None, lat: float | None, lon: float | None
) -> tuple[tuple[float, float] | None, str]:
    """The location for WMM: the options, else the median of the CSV's lat,lon columns."""
    if (lat is None) != (lon is None):
        raise ConfigError("--lat-deg and --lon-deg go together")
    if lat is not None and lon is not None:
        return (lat, lon), "--lat-deg/--lon-deg"
    import numpy as np

    pos = None if samples is None else samples.position
    if pos is not None and np.isfinite(pos).all(axis=1).any():
        ok = np.isfinite(pos).all(axis=1)
        return (float(np.median(pos[ok, 0])), float(np.median(pos[ok, 1]))), "median of the lat,lon columns"
    return None, ""


def summary(cal: Calibration, *, out: Path | None = None, extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """Machine-readable summary (the ``--json`` document)."""
    doc: dict[str, Any] = {"calibration": cal.to_dict(), "fit": cal.fit_info(), "output": str(out) if out else None}
    if extra:
        doc.update(extra)
    return doc


def print_summary(
    cal: Calibration, *, out: Path | None, plot: Path | None = None, extra: dict[str, Any] | None = None
) -> None:
    """Readable summary on stdout (a table on a terminal); ``wrote …`` facts on stderr."""
    import numpy as np

    unit = f" {cal.units}" if cal.units else ""
    table = Rows()
    table.add_row("model", f"{cal.model}  ({cal.reason})")
    table.add_row("field strength H", f"{cal.field_strength:.5g}{unit}")
    table.add_row("hard iron b", "[" + ", ".join(f"{v:.4g}" for v in cal.hard_iron) + f"]{unit}")
    table.add_row("soft iron K_c", "; ".join("[" + ", ".join(f"{v:8.5f}" for v in row) + "]" for row in cal.soft_iron))
    angle = float(np.degrees(np.arccos(np.clip((np.trace(cal.rotation) - 1.0) / 2.0, -1.0, 1.0))))
    table.add_row("alignment", f"{'estimated' if cal.rotation_estimated else 'not estimated'}, {angle:.3f}°")
    if cal.dip_deg is not None:
        table.add_row("dip", f"{cal.dip_deg:.3f}°")
    table.add_row("residual RMS", f"{cal.residual_rms:.4g}{unit}  ({cal.residual_rms / cal.field_strength:.3%} of H)")
    table.add_row("coverage", f"{cal.coverage:.0%}")
    table.add_row("expected heading error", f"{cal.expected_heading_error_deg:.4f}° (1σ)")
    table.add_row("samples", f"{cal.n_samples} used, {cal.n_dropped} non-finite dropped, {cal.n_outliers} outliers")
    for key, value in (extra or {}).items():
        table.add_row(key.replace("_", " "), str(value))
    table.add_row("written to", str(out) if out else "(not written: no --out)")
    stdout.print("magnetometer calibration", style="bold", highlight=False)
    print_rows(table.rows)
    for w in cal.warnings:
        print_warning(w)
    for path in (out, plot):
        if path is not None:
            print_fact(f"wrote {path}")


def _demo(seed: int) -> tuple[FloatArray, FloatArray, float, float, dict[str, Any]]:
    import numpy as np

    from headingkit.calibration.sampling import SEED_SOFT_IRON, sample_static
    from headingkit.fusion.wmm import earth_field

    field = earth_field(*DEMO_LOCATION, when=DEMO_YEAR)
    h, dip = field.field_strength_ut, field.dip_deg
    hard = np.array([12.0, -7.5, 25.0])
    samples = sample_static(
        2000,
        soft_iron=SEED_SOFT_IRON,
        hard_iron=hard,
        field_strength=h,
        dip_deg=dip,
        noise=0.15,
        acc_noise=0.02,
        seed=seed,
    )
    info = {
        "demo": f"2000 simulated static samples, Munich field H={h:.2f} µT dip={dip:.2f}°, seed K_e, "
        f"hard iron {hard.tolist()} µT, noise 0.15 µT"
    }
    return samples.mag, samples.acc, h, dip, info


def _demo_heading_check(cal: Calibration, h: float, dip: float) -> float:
    """Max heading error (deg) of the demo calibration on the seed's grid (roll, pitch ∈ {0, 30}², 36 headings)."""
    import numpy as np

    from headingkit.calibration.sampling import SEED_SOFT_IRON, sample_static, tilt_heading_deg
    from headingkit.conventions import quat_from_euler, quat_to_euler, quat_to_matrix

    grid = np.array([(r, p, y) for r in (0.0, 30.0) for p in (0.0, 30.0) for y in range(0, 360, 10)], dtype=float)
    rad = np.radians(grid)
    q = quat_from_euler(rad[:, 0], rad[:, 1], rad[:, 2])
    check = sample_static(1, field_strength=h, dip_deg=dip)
    h_b = np.swapaxes(quat_to_matrix(q), -1, -2) @ check.field_ned
    raw = h_b @ SEED_SOFT_IRON.T + np.array([12.0, -7.5, 25.0])
    roll, pitch, _ = quat_to_euler(q)
    psi = tilt_heading_deg(cal.apply(raw), roll, pitch)
    return float(np.max(np.abs((psi - grid[:, 2] + 180.0) % 360.0 - 180.0)))


def register(app: typer.Typer) -> None:
    """Add ``calibrate`` to the app."""

    @app.command("calibrate")
    def calibrate(
        input_csv: Annotated[
            Path | None,
            typer.Argument(
                metavar="INPUT",
                help="CSV with header mx,my,mz (optional t, ax,ay,az, gx,gy,gz, lat,lon, cog_deg,sog_mps).",
                exists=True,
                dir_okay=False,
            ),
        ] = None,
        out: Annotated[Path | None, typer.Option("--out", "-o", help="Calibration TOML to write.")] = None,
        model: Annotated[str, typer.Option(help=f"Model: {' | '.join(FIT_MODELS)}.")] = "auto",
        field_strength: Annotated[
            float | None, typer.Option("--field-strength", help="Expected field strength H (input unit).")
        ] = None,
        dip_deg: Annotated[float | None, typer.Option("--dip-deg", help="Expected dip, deg (ground model).")] = None,
        lat_deg: Annotated[
            float | None,
            typer.Option(
                "--lat-deg",
                help="Latitude, deg: H and dip from WMM, in the input's unit (default: the CSV's lat,lon columns).",
            ),
        ] = None,
        lon_deg: Annotated[float | None, typer.Option("--lon-deg", help="Longitude, deg (with --lat-deg).")] = None,
        units: Annotated[str, typer.Option(help=f"Field unit of the input: {', '.join(PLAUSIBLE_FIELD)}.")] = "uT",
        ground_convention: Annotated[
            str, typer.Option(help="Ground-model frame convention: auto | lower (lower-triangular K_c) | symmetric.")
        ] = "auto",
        plot: Annotated[Path | None, typer.Option("--plot", help="Write a PNG report here.")] = None,
        force: Annotated[bool, typer.Option("--force", help="Replace existing --out / --plot files.")] = False,
        json_out: Annotated[bool, typer.Option("--json", help="Print a machine-readable summary.")] = False,
        demo: Annotated[bool, typer.Option("--demo", help="Calibrate simulated data (no INPUT).")] = False,
        seed: Annotated[int, typer.Option(help="Seed of the --demo data.")] = 0,
    ) -> None:
        """Fit a magnetometer calibration (hard iron, soft iron, alignment) and write it as TOML."""
        if out is not None:
            check_output_file(out, force=force, option="--out", suffixes=(".toml",))
        if plot is not None:
            check_output_file(plot, force=force, option="--plot", suffixes=(".png",))
        import numpy as np

        from headingkit.calibration import FitSettings, fit

        if model not in FIT_MODELS:
            raise ConfigError(f"--model {model!r}: must be one of {', '.join(FIT_MODELS)}")
        if units not in PLAUSIBLE_FIELD:
            raise ConfigError(f"--units {units!r}: must be one of {', '.join(PLAUSIBLE_FIELD)}")
        if demo == (input_csv is not None):
            raise InputError("give either INPUT or --demo")
        samples = read_samples_csv(input_csv) if input_csv is not None else None
        location, where = _location(samples, lat_deg, lon_deg)
        field_strength, dip_deg, extra = reference_field(units, field_strength, dip_deg, location, where)
        if samples is None:
            mag, acc, h_demo, dip_demo, extra = _demo(seed)
            samples = CalibrationSamples(mag=mag, acc=acc)
            field_strength = field_strength if field_strength is not None else h_demo
            dip_deg = dip_deg if dip_deg is not None else dip_demo
        settings = FitSettings(field_range=PLAUSIBLE_FIELD[units], ground_convention=ground_convention)
        if not json_out:
            stderr.print(f"fitting {len(samples.mag)} samples…", highlight=False)
        aided = samples.gyr is not None and samples.t is not None and samples.acc is not None
        cal = fit(
            samples.mag, accel=samples.acc, gyro=samples.gyr if aided else None, t=samples.t if aided else None,
            model=model, field_strength=field_strength, dip_deg=dip_deg, settings=settings, units=units,
        )  # fmt: skip
        mag = samples.mag
        if demo and field_strength is not None and dip_deg is not None:  # always set by the demo
            extra["demo_max_heading_error_deg"] = round(_demo_heading_check(cal, field_strength, dip_deg), 4)
        if plot is not None:  # the report first: a failure leaves neither file
            from headingkit.calibration.report import write_report

            with replacing(plot) as tmp:
                write_report(tmp, mag[np.all(np.isfinite(mag), axis=1)], cal)
                if out is not None:
                    cal.save(out)
        elif out is not None:
            cal.save(out)
        if json_out:
            print_json(summary(cal, out=out, extra=extra | ({"plot": str(plot)} if plot else {})))
        else:
            print_summary(cal, out=out, plot=plot, extra=extra)
