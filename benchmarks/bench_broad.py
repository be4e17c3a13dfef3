"""headingkit on the ten BROAD development trials against VQF online and offline, in sample and held out.

Every setting of the cross-validation grid (``tests/fusion/broad_cv.py``) runs on every trial; the in-sample table
is the setting the rule picks on all ten (the shipped defaults), the held-out table scores each trial with the
setting picked on the other nine. Prints figures; the bounds are asserted by ``tests/fusion/test_broad.py``.

    python benchmarks/bench_broad.py [--workers 2]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "fusion"))
from broad_cv import GRID, cross_validate, is_disturbed, run_grid, trial_paths


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    start = time.perf_counter()
    grid = run_grid(trial_paths(), workers=args.workers)
    cv = cross_validate(grid)
    chosen = grid.settings[cv.in_sample_choice]
    print(
        f"grid {GRID}: {len(grid.settings)} settings × {len(grid.names)} trials in {time.perf_counter() - start:.0f} s"
    )
    print(f"in-sample choice (= the defaults): {chosen}")
    print()
    print("| trial | headingkit (defaults) | held out | VQF online | VQF offline |")
    print("|---|---|---|---|---|")
    for i, name in enumerate(grid.names):
        a, b, v, o = cv.in_sample[i], cv.held_out[i], grid.vqf[i], grid.vqf_offline[i]
        print(f"| {name} | {a.heading:.2f} / {a.inclination:.2f} | {b.heading:.2f} / {b.inclination:.2f} | "
              f"{v.heading:.2f} / {v.inclination:.2f} | {o.heading:.2f} / {o.inclination:.2f} |")  # fmt: skip
    disturbed = [i for i, n in enumerate(grid.names) if is_disturbed(n)]
    for label, idx in (("mean", list(range(len(grid.names)))), ("mean, disturbed four", disturbed)):
        cols = [cv.in_sample, cv.held_out, grid.vqf, grid.vqf_offline]
        cells = [f"{np.mean([c[i].heading for i in idx]):.2f} / {np.mean([c[i].inclination for i in idx]):.2f}"
                 for c in cols]  # fmt: skip
        print(f"| **{label}** | " + " | ".join(f"**{c}**" for c in cells) + " |")
    share = sum(s.within_2sigma for s in cv.in_sample) / sum(s.counted for s in cv.in_sample)
    worst = max(s.heading / max(v.heading, 1.0) for s, v in zip(cv.in_sample, grid.vqf, strict=True))
    print()
    print(f"heading within 2σ over the movement samples: {share:.1%}; worst trial / max(VQF, 1°): {worst:.2f}")
    held = {grid.names[i][:2]: grid.settings[k] for i, k in enumerate(cv.held_out_choice) if k != cv.in_sample_choice}
    print(f"held-out choices that differ from the defaults: {held or 'none'}")


if __name__ == "__main__":
    main()
