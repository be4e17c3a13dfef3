"""Start-up and fail-fast times of the ``headingkit`` command, as a user meets them (printed, never asserted).

Run: ``python benchmarks/bench_startup.py [--repeat N]``.

Each case runs the installed console script (``headingkit`` beside this interpreter) as a fresh process — the whole
process: interpreter start, imports, argument parsing, the check, the message — ``N`` times; printed are the
median and the best wall time and the median CPU time (user + system of the child, what a loaded machine does not
inflate as much). The bad-input cases must fail with their message and exit code; a case that does not is
reported as such.
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _headingkit() -> str:
    beside = Path(sys.executable).with_name("headingkit")
    return str(beside) if beside.exists() else (shutil.which("headingkit") or "headingkit")


def _once(argv: list[str], cwd: Path) -> tuple[float, float, int, str]:
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run(argv, cwd=cwd, capture_output=True, text=True, check=False)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    lines = [ln.strip(" │╭╮╰╯─") for ln in (proc.stderr or proc.stdout).strip().splitlines()]
    said = [ln for ln in lines if "rror" in ln or "nvalid" in ln or "does not exist" in ln] or [
        ln for ln in lines if ln
    ]
    return wall, cpu, proc.returncode, said[0] if said else ""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=7)
    args = parser.parse_args()
    hk = _headingkit()
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        (d / "existing.toml").write_text("keep", encoding="utf-8")
        (d / "in.csv").write_text("mx,my,mz\n1,2,3\n", encoding="utf-8")
        vehicle = str(ROOT / "configs" / "simulated.toml")
        cases = [
            ("headingkit --help", [hk, "--help"], 0),
            ("headingkit run --help", [hk, "run", "--help"], 0),
            ("config check nope.toml", [hk, "config", "check", "nope.toml"], 2),
            ("replay nope.mcap", [hk, "replay", "nope.mcap", "--vehicle", vehicle, "--out", "new.mcap"], 2),
            ("calibrate --out existing", [hk, "calibrate", "in.csv", "--out", "existing.toml"], 6),
            ("calibrate --out missing/x", [hk, "calibrate", "in.csv", "--out", "missing/x.toml"], 2),
            ("simulate --truth missing/", [hk, "simulate", "--out", "a.log", "--truth", "missing/t.csv"], 2),
            ("config check (valid)", [hk, "config", "check", vehicle], 0),
        ]
        load = os.getloadavg()[0]
        print(f"headingkit start-up, {args.repeat} runs each, whole process ({hk}); load average {load:.2f}")
        print(f"{'case':30s} {'median s':>9s} {'best s':>7s} {'CPU s':>6s}  exit  message")
        for name, argv, expected in cases:
            runs = [_once(argv, d) for _ in range(args.repeat)]
            walls, cpus = [r[0] for r in runs], [r[1] for r in runs]
            code, message = runs[-1][2], runs[-1][3]
            flag = "" if code == expected else f"  (expected exit {expected}!)"
            print(
                f"{name:30s} {statistics.median(walls):9.3f} {min(walls):7.3f} {statistics.median(cpus):6.3f}  "
                f"{code:4d}  {message[:70]}{flag}"
            )


if __name__ == "__main__":
    main()
