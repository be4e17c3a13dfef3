"""Picture of the disturbance model at work: heading error over time on BROAD trials with the field's trust state,
headingkit (defaults) beside VQF online. Writes docs/img/field-trust.png (or --out).

    python benchmarks/plot_field_trust.py [--out docs/img/field-trust.png]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from vqf import VQF

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "fusion"))
from broad_cv import heading_error_deg, trial_paths  # noqa: E402
from fusion_helpers import load_broad, q_nb_to_sensor_enu  # noqa: E402

from headingkit.fusion import estimate  # noqa: E402
from headingkit.fusion.field_trust import FieldState  # noqa: E402

TRIALS = ("30_", "34_")
COLOURS = {FieldState.DISTURBED: "#f4b183", FieldState.SENSOR_FIXED: "#9dc3e6", FieldState.DEGRADED: "#c9c9c9"}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "img" / "field-trust.png")
    args = parser.parse_args()
    fig, axes = plt.subplots(len(TRIALS), 1, figsize=(11, 3.2 * len(TRIALS)), sharex=False)
    for ax, prefix in zip(axes, TRIALS, strict=True):
        trial = load_broad(next(p for p in trial_paths() if p.stem.startswith(prefix)))
        res = estimate(trial.t, trial.gyr, trial.acc, trial.mag)
        q_vqf = VQF(1.0 / trial.rate_hz).updateBatch(trial.gyr_s, trial.acc_s, trial.mag_s)["quat9D"]
        ours = heading_error_deg(q_nb_to_sensor_enu(res.quat), trial.ref_enu)
        theirs = heading_error_deg(q_vqf, trial.ref_enu)
        for state, colour in COLOURS.items():
            on = res.field_state == state
            ax.fill_between(trial.t, -1, 1, where=on, transform=ax.get_xaxis_transform(), color=colour, lw=0,
                            label=state.name.lower().replace("_", "-"))  # fmt: skip
        ax.plot(trial.t, theirs, color="#7f7f7f", lw=0.8, label="VQF online")
        ax.plot(trial.t, ours, color="#1f4e79", lw=1.0, label="headingkit")
        sigma = res.heading_sigma_deg
        ax.fill_between(trial.t, -2 * sigma, 2 * sigma, color="#1f4e79", alpha=0.12, lw=0, label="headingkit ±2σ")
        ax.set_ylim(-15, 15)
        ax.set_ylabel("heading error, deg")
        ax.set_title(trial.name)
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper left", ncol=4, fontsize=8)
    axes[-1].set_xlabel("time, s")
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=110)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
