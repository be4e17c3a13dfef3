"""Real data: headingkit against VQF on the ten BROAD development trials with the benchmark's own metrics.

One set of defaults for every trial; the defaults are what leave-one-out cross-validation's rule picks on all ten
(:mod:`broad_cv`), and the figure that counts is the held-out one.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from broad_cv import GRID, CrossValidation, GridResults, cross_validate, is_disturbed, run_grid, trial_paths
from fusion_helpers import BroadTrial, broad_errors_deg, load_broad, q_nb_to_sensor_enu

from headingkit.conventions import R_FRD_FLU, R_NED_ENU, quat_from_matrix, quat_to_matrix
from headingkit.fusion import FusionSettings, estimate

VQF_README_MEAN_HEADING = 3.21  # ../shared/data/broad-more/README.md: VQF online on the ten trials


@pytest.fixture(scope="module")
def grid() -> GridResults:
    paths = trial_paths()
    if len(paths) != 10:
        pytest.fail(f"expected the ten BROAD development trials in ../shared/data, found {len(paths)}")
    return run_grid(paths)


@pytest.fixture(scope="module")
def cv(grid: GridResults) -> CrossValidation:
    return cross_validate(grid)


def test_frame_conversion_verified_on_the_reference(broad_trials: list[BroadTrial]) -> None:
    """The reference, taken to FRD/NED, must map measured gravity to down and the field to magnetic north."""
    trial = broad_trials[0]
    ok = np.isfinite(trial.ref_enu[:, 0])
    first = np.flatnonzero(ok)[:2000]  # the trial starts at rest
    r_enu_s = quat_to_matrix(trial.ref_enu[first])
    r_nb = R_NED_ENU @ r_enu_s @ R_FRD_FLU  # FRD body → NED
    f_n = np.einsum("nij,nj->ni", r_nb, trial.acc[first]).mean(axis=0)
    m_n = np.einsum("nij,nj->ni", r_nb, trial.mag[first]).mean(axis=0)
    # Specific force at rest points up (−z in NED) with |f| ≈ g; 1 % covers the sensor's scale error.
    assert f_n[2] < 0 and abs(np.hypot(f_n[0], f_n[1])) < 0.01 * abs(f_n[2])
    # "The reference frame is aligned with magnetic north": horizontal field along +N within 2°, pointing down.
    assert m_n[0] > 0 and abs(np.degrees(np.arctan2(m_n[1], m_n[0]))) < 2.0 and m_n[2] > 0
    # Round trip: our conversion back to sensor→ENU reproduces the reference (up to sign).
    back = q_nb_to_sensor_enu(quat_from_matrix(r_nb))
    assert np.allclose(np.abs(np.sum(back * trial.ref_enu[first], axis=1)), 1.0, atol=1e-9)


def test_defaults_are_the_cross_validation_rules_choice(grid: GridResults, cv: CrossValidation) -> None:
    """The shipped defaults are the grid setting the rule picks on all ten trials (no hand-tuned exception)."""
    defaults = FusionSettings()
    chosen = grid.settings[cv.in_sample_choice]
    assert {k: getattr(defaults, k) for k in GRID} == chosen


def test_ten_trials_against_vqf(grid: GridResults, cv: CrossValidation, capsys: pytest.CaptureFixture[str]) -> None:
    """The issue's bounds: held-out mean ≤ VQF online on all ten and on the four disturbed; in-sample ≤ 0.9 × VQF;
    no trial above 1.3 × max(VQF, 1°); inclination ≤ VQF + 0.1°."""
    names, vqf = grid.names, grid.vqf
    disturbed = [i for i, n in enumerate(names) if is_disturbed(n)]
    with capsys.disabled():
        print("\ntrial                               in-sample   held-out    VQF online  VQF offline (heading/incl, °)")
        for i, n in enumerate(names):
            a, b, v, o = cv.in_sample[i], cv.held_out[i], vqf[i], grid.vqf_offline[i]
            print(f"{n:35s} {a.heading:5.2f}/{a.inclination:4.2f}  {b.heading:5.2f}/{b.inclination:4.2f}  "
                  f"{v.heading:5.2f}/{v.inclination:4.2f}  {o.heading:5.2f}/{o.inclination:4.2f}")  # fmt: skip

    def mean(scores: list, idx: list[int] | None = None, attr: str = "heading") -> float:  # type: ignore[type-arg]
        idx = list(range(len(scores))) if idx is None else idx
        return float(np.mean([getattr(scores[i], attr) for i in idx]))

    with capsys.disabled():
        print(f"mean heading: in-sample {mean(cv.in_sample):.2f}, held-out {mean(cv.held_out):.2f}, "
              f"VQF {mean(vqf):.2f}; disturbed four: held-out {mean(cv.held_out, disturbed):.2f}, "
              f"VQF {mean(vqf, disturbed):.2f}")  # fmt: skip
    assert abs(mean(vqf) - VQF_README_MEAN_HEADING) < 0.05  # else the comparison itself is broken
    assert len(disturbed) == 4
    assert mean(cv.held_out) <= mean(vqf)
    assert mean(cv.held_out, disturbed) <= mean(vqf, disturbed)
    assert mean(cv.in_sample) <= 0.9 * mean(vqf)
    worst = max(s.heading / max(v.heading, 1.0) for s, v in zip(cv.in_sample, vqf, strict=True))
    assert worst <= 1.3
    assert mean(cv.in_sample, attr="inclination") <= mean(vqf, attr="inclination") + 0.1


def test_heading_sigma_is_honest_on_broad(cv: CrossValidation) -> None:
    """Over the movement samples of the ten trials, |error| ≤ 2σ for 85–99 % of them."""
    share = sum(s.within_2sigma for s in cv.in_sample) / sum(s.counted for s in cv.in_sample)
    print(f"\nheading within 2σ on BROAD: {share:.1%}")
    assert 0.85 <= share <= 0.99


def _rotate_trial(trial: BroadTrial, r_mount: np.ndarray) -> BroadTrial:
    """The same motion seen by a sensor mounted ``r_mount`` (new body ← old body) differently."""
    return dataclasses.replace(trial, gyr=trial.gyr @ r_mount.T, acc=trial.acc @ r_mount.T, mag=trial.mag @ r_mount.T)


@pytest.mark.parametrize(
    "r_mount",
    [np.diag([1.0, -1.0, -1.0]), np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])],
    ids=["upside-down", "on-its-side"],
)
def test_error_does_not_depend_on_how_the_sensor_is_mounted(r_mount: np.ndarray) -> None:
    """A trial fed in another sensor frame (z up instead of down, x vertical) gives the same attitude error."""
    trial = load_broad(next(p for p in trial_paths() if p.stem.startswith("28_")))
    base = estimate(trial.t, trial.gyr, trial.acc, trial.mag)
    turned = _rotate_trial(trial, r_mount)
    res = estimate(turned.t, turned.gyr, turned.acc, turned.mag)
    # q_nb of the old body = q_nb(new body) ⊗ q(new ← old)
    back = quat_from_matrix(quat_to_matrix(res.quat) @ r_mount)
    e0 = broad_errors_deg(q_nb_to_sensor_enu(base.quat), trial.ref_enu, trial.movement)
    e1 = broad_errors_deg(q_nb_to_sensor_enu(back), trial.ref_enu, trial.movement)
    print(f"\nmounted {r_mount.tolist()}: heading {e1[1]:.3f}° (as recorded {e0[1]:.3f}°)")
    assert abs(e1[1] - e0[1]) < 0.05 and abs(e1[2] - e0[2]) < 0.05
