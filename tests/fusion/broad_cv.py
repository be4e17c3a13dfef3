"""Evaluation discipline on BROAD: the ten development trials, VQF beside us, and leave-one-out parameter choice.

Used by ``tests/fusion/test_broad.py`` (which asserts the issue's bounds) and ``benchmarks/bench_broad.py`` (which
prints the tables). Nothing here knows a trial by name: every trial gets the same settings, and the settings are
chosen by one rule from :data:`GRID`:

    among the grid's settings whose mean inclination RMSE over the scored trials is at most VQF's + 0.1° and whose
    worst trial is at most 1.2 × VQF's heading RMSE (floor 1°; the issue's bound is 1.3, kept with a margin so that
    a trial not scored does not cross it), the one with the lowest mean heading RMSE (if none qualifies, the lowest
    heading + inclination).

*In sample* applies the rule to all ten trials; the chosen settings are the shipped defaults (a test checks it).
*Leave one out* applies it to nine and scores the tenth with the result, for each trial in turn: the figure to
expect on a trial the defaults never saw.
"""

from __future__ import annotations

import itertools
import multiprocessing
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from fusion_helpers import BroadTrial, broad_errors_deg, load_broad, q_nb_to_sensor_enu

from headingkit.conventions import quat_conjugate, quat_multiply
from headingkit.fusion import FusionSettings, HeadingResult, estimate
from headingkit.fusion.smoother import forward_and_smoothed

SHARED_DATA = Path(__file__).resolve().parents[3] / "shared" / "data"
TRIAL_DIRS = (SHARED_DATA / "broad", SHARED_DATA / "broad-more")

#: The parameters chosen by cross-validation and the values tried (every combination).
GRID: dict[str, tuple[float, ...]] = {
    "mag_noise_deg": (8.0, 12.0),
    "acc_noise_deg": (2.5, 4.0),
    "mag_direction_sigma_deg": (0.7, 1.5),
}
INCLINATION_MARGIN_DEG = 0.1
WORST_RATIO = 1.2


def trial_paths() -> list[Path]:
    """The ten development trials (the six of ``broad/`` and the four of ``broad-more/``), in name order."""
    return sorted(p for d in TRIAL_DIRS for p in d.glob("*.npz"))


def grid_settings() -> list[dict[str, float]]:
    """Every combination of :data:`GRID` as keyword arguments of :class:`FusionSettings`."""
    keys = list(GRID)
    return [dict(zip(keys, values, strict=True)) for values in itertools.product(*GRID.values())]


@dataclass(frozen=True)
class Score:
    """One trial's figures (deg RMS over the movement samples)."""

    heading: float
    inclination: float
    within_2sigma: int  # movement samples with |heading error| ≤ 2σ
    counted: int  # movement samples with a reference


def heading_error_deg(q_est_enu: np.ndarray, q_ref_enu: np.ndarray) -> np.ndarray:
    """Signed heading error (deg) per sample, the benchmark's definition 2·atan(z_d / w_d)."""
    qd = quat_multiply(q_est_enu, quat_conjugate(q_ref_enu))
    return np.degrees(2.0 * np.arctan(qd[:, 3] / qd[:, 0]))  # type: ignore[no-any-return]


def score_headingkit(trial: BroadTrial, overrides: dict[str, float] | None = None) -> Score:
    res = estimate(trial.t, trial.gyr, trial.acc, trial.mag, settings=FusionSettings(**(overrides or {})))
    return score_result(trial, res)


def score_smoothed(trial: BroadTrial) -> tuple[Score, Score]:
    """The defaults' forward filter and the smoother over it (one forward pass): ``(forward, smoothed)``."""
    forward, smoothed = forward_and_smoothed(trial.t, trial.gyr, trial.acc, trial.mag)
    return score_result(trial, forward), score_result(trial, smoothed)


def score_result(trial: BroadTrial, res: HeadingResult) -> Score:
    """The BROAD figures of one headingkit result on its trial."""
    q = q_nb_to_sensor_enu(res.quat)
    _, heading, inclination = broad_errors_deg(q, trial.ref_enu, trial.movement)
    err = np.abs(heading_error_deg(q, trial.ref_enu))
    ok = trial.movement & np.isfinite(err)
    within = int(np.sum(err[ok] <= 2.0 * res.heading_sigma_deg[ok]))
    return Score(heading, inclination, within, int(ok.sum()))


def score_vqf(trial: BroadTrial, *, offline: bool) -> Score:
    from vqf import VQF, offlineVQF

    dt = 1.0 / trial.rate_hz
    if offline:
        quat = offlineVQF(trial.gyr_s, trial.acc_s, trial.mag_s, dt)["quat9D"]
    else:
        quat = VQF(dt).updateBatch(trial.gyr_s, trial.acc_s, trial.mag_s)["quat9D"]
    _, heading, inclination = broad_errors_deg(quat, trial.ref_enu, trial.movement)
    return Score(heading, inclination, 0, 0)


def _grid_job(args: tuple[Path, dict[str, float]]) -> Score:
    path, overrides = args
    return score_headingkit(load_broad(path), overrides)


def smoothed_job(path: Path) -> tuple[Score, Score, Score]:
    """One trial's forward, smoothed and offline-VQF scores (for a process pool)."""
    trial = load_broad(path)
    return (*score_smoothed(trial), score_vqf(trial, offline=True))


def _vqf_job(args: tuple[Path, bool]) -> Score:
    path, offline = args
    return score_vqf(load_broad(path), offline=offline)


@dataclass(frozen=True)
class GridResults:
    """Every grid setting on every trial, and VQF online and offline on every trial."""

    names: list[str]
    settings: list[dict[str, float]]
    scores: list[list[Score]]  # [setting][trial]
    vqf: list[Score]
    vqf_offline: list[Score]


def run_grid(paths: Sequence[Path], workers: int = 2) -> GridResults:
    """Score every :func:`grid_settings` entry and VQF on every trial (``workers`` spawned processes)."""
    settings = grid_settings()
    jobs: list[Any] = [(p, s) for s in settings for p in paths]
    with multiprocessing.get_context("spawn").Pool(workers) as pool:
        flat = pool.map(_grid_job, jobs)
        vqf = pool.map(_vqf_job, [(p, False) for p in paths])
        vqf_offline = pool.map(_vqf_job, [(p, True) for p in paths])
    n = len(paths)
    scores = [flat[i * n : (i + 1) * n] for i in range(len(settings))]
    return GridResults([p.stem for p in paths], settings, scores, vqf, vqf_offline)


def choose(results: GridResults, trials: Sequence[int]) -> int:
    """The rule of the module docstring over the trial indices ``trials``; returns a setting index."""
    vqf_incl = float(np.mean([results.vqf[i].inclination for i in trials]))
    means = [
        (float(np.mean([s[i].heading for i in trials])), float(np.mean([s[i].inclination for i in trials])))
        for s in results.scores
    ]
    worst = [max(s[i].heading / max(results.vqf[i].heading, 1.0) for i in trials) for s in results.scores]
    ok = [
        k for k, (_, incl) in enumerate(means) if incl <= vqf_incl + INCLINATION_MARGIN_DEG and worst[k] <= WORST_RATIO
    ]
    if ok:
        return min(ok, key=lambda k: means[k][0])
    return min(range(len(means)), key=lambda k: means[k][0] + means[k][1])


@dataclass(frozen=True)
class CrossValidation:
    in_sample_choice: int
    in_sample: list[Score]  # the in-sample choice on every trial
    held_out_choice: list[int]  # per trial: the setting chosen on the other nine
    held_out: list[Score]  # per trial: its score with that setting


def cross_validate(results: GridResults) -> CrossValidation:
    everything = list(range(len(results.names)))
    best = choose(results, everything)
    held_choice = [choose(results, [j for j in everything if j != i]) for i in everything]
    held = [results.scores[k][i] for i, k in enumerate(held_choice)]
    return CrossValidation(best, results.scores[best], held_choice, held)


DISTURBED = "disturbed"


def is_disturbed(name: str) -> bool:
    """BROAD names its magnetically disturbed trials ``…_disturbed_…`` (the benchmark's own labels)."""
    return f"_{DISTURBED}_" in name
