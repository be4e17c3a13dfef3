"""A recording at a glance: heading over time (vs truth when the log has it), σ, magnetic rejections, the residual
sphere deviation and every calibration event, as one PNG (``headingkit logs plot``)."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from headingkit.conventions import wrap_180
from headingkit.errors import InputError
from headingkit.recording import read_messages, read_tables

__all__ = ["Timeline", "load_timeline", "plot_timeline"]

EVENT_COLOURS = {
    "triggered": "tab:orange",
    "candidate": "tab:purple",
    "accepted": "tab:green",
    "rejected": "tab:red",
    "rolled_back": "black",
}


@dataclass(slots=True)
class Timeline:
    """Time series of one drive, times in s from the first ``/heading`` message."""

    t0_ns: int
    t: np.ndarray
    heading_deg: np.ndarray
    true_heading_deg: np.ndarray
    sigma_deg: np.ndarray
    roll_deg: np.ndarray
    pitch_deg: np.ndarray
    mag_rejected: np.ndarray
    truth_true_heading_deg: np.ndarray | None
    residual_t: np.ndarray
    residual_rel: np.ndarray
    events: list[tuple[float, str, str]]

    @property
    def error_deg(self) -> np.ndarray | None:
        """True-heading error vs the recorded truth (wrapped), or None without ``/truth/pose``."""
        if self.truth_true_heading_deg is None:
            return None
        return wrap_180(self.true_heading_deg - self.truth_true_heading_deg)


def load_timeline(paths: list[Path]) -> Timeline:
    """Read ``/heading``, ``/truth/pose``, ``/calibration/residual`` and ``/calibration/events`` of a recording.

    Raises:
        InputError: the recording has no ``/heading`` messages.
    """
    tables = read_tables(paths, ["/heading", "/truth/pose"])
    head = tables["/heading"]
    if len(head) == 0:
        raise InputError(f"{', '.join(map(str, paths))}: no /heading messages to plot (was it recorded by run?)")
    residual: list[tuple[int, float]] = []
    events: list[tuple[int, str, str]] = []
    for msg in read_messages(paths, topics=["/calibration/residual", "/calibration/events"]):
        d = msg.data
        if msg.topic == "/calibration/residual":
            if "mean_norm" in d and d.get("field_strength"):
                residual.append((msg.t_ns, float(d["mean_norm"]) / float(d["field_strength"]) - 1.0))
        else:
            events.append((msg.t_ns, str(d["kind"]), str(d.get("reason", ""))))
    t_ns = head.t_ns
    t0 = int(t_ns[0])
    truth = tables["/truth/pose"]
    truth_arr = truth.at("true_heading_deg", t_ns) if len(truth) else None

    def col(key: str) -> np.ndarray:
        return np.asarray(head[key], dtype=float)

    return Timeline(
        t0_ns=t0,
        t=(t_ns - t0) / 1e9,
        heading_deg=col("heading_deg"),
        true_heading_deg=col("true_heading_deg"),
        sigma_deg=col("heading_sigma_deg"),
        roll_deg=col("roll_deg"),
        pitch_deg=col("pitch_deg"),
        mag_rejected=head["flags.mag_rejected"].astype(bool),
        truth_true_heading_deg=truth_arr,
        residual_t=np.array([(tn - t0) / 1e9 for tn, _ in residual]),
        residual_rel=np.array([r for _, r in residual]),
        events=[((tn - t0) / 1e9, kind, reason) for tn, kind, reason in events],
    )


def _spans(mask: np.ndarray, t: np.ndarray) -> list[tuple[float, float]]:
    """(start, end) times of the runs where ``mask`` is true."""
    if not mask.any():
        return []
    edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(np.int8), [0]])))
    return [(float(t[a]), float(t[min(b, len(t)) - 1])) for a, b in zip(edges[::2], edges[1::2], strict=True)]


def plot_timeline(tl: Timeline, out: str | os.PathLike[str], *, title: str = "") -> Path:
    """Write the timeline PNG (atomically) and return its path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out)
    err = tl.error_deg
    rows = 4 if err is not None else 3
    fig, axes = plt.subplots(rows, 1, figsize=(12, 2.6 * rows + 0.6), sharex=True, constrained_layout=True)
    ax = axes[0]
    ax.plot(tl.t, tl.true_heading_deg, lw=1.0, label="true heading (headingkit)")
    if tl.truth_true_heading_deg is not None:
        ax.plot(tl.t, tl.truth_true_heading_deg, lw=0.8, color="black", ls="--", label="truth")
    ax.set_ylim(0, 360)
    ax.set_yticks(range(0, 361, 90))
    ax.set_ylabel("heading [deg]")
    ax.legend(loc="upper right", fontsize=8)
    rejected = _spans(tl.mag_rejected, tl.t)
    i = 1
    if err is not None:
        ax = axes[i]
        ax.plot(tl.t, err, lw=0.8, label="error vs truth")
        ax.fill_between(tl.t, -2 * tl.sigma_deg, 2 * tl.sigma_deg, color="tab:blue", alpha=0.15, label="±2σ")
        steady = err[tl.t > min(10.0, tl.t[-1] / 2)]
        rmse = float(np.sqrt(np.nanmean(steady**2))) if steady.size else float("nan")
        ax.set_title(f"true-heading error vs truth: RMSE {rmse:.2f}° (after 10 s)", fontsize=9, loc="left")
        lim = max(
            1.0,
            float(np.nanpercentile(np.abs(err), 99.5)) * 1.3,
            float(np.nanmax(2 * tl.sigma_deg[tl.t > 10.0], initial=0.0)),
        )
        ax.set_ylim(-lim, lim)
        ax.set_ylabel("error [deg]")
        ax.legend(loc="upper right", fontsize=8)
        i += 1
    else:
        axes[0].fill_between(tl.t, tl.true_heading_deg - 2 * tl.sigma_deg, tl.true_heading_deg + 2 * tl.sigma_deg,
                             alpha=0.2, label="±2σ")  # fmt: skip
    ax = axes[i]
    ax.plot(tl.t, tl.roll_deg, lw=0.8, label="roll")
    ax.plot(tl.t, tl.pitch_deg, lw=0.8, label="pitch")
    ax.set_ylabel("attitude [deg]")
    ax.legend(loc="upper right", fontsize=8)
    i += 1
    ax = axes[i]
    if tl.residual_t.size:
        ax.plot(tl.residual_t, 100 * tl.residual_rel, lw=1.0, color="tab:brown", label="‖h_cal‖/H − 1 (monitor window)")
    ax.axhline(0.0, color="grey", lw=0.5)
    ax.set_ylabel("residual [% of H]")
    ax.set_xlabel("time [s]")
    for t_ev, kind, _reason in tl.events:
        for a in axes:
            a.axvline(t_ev, color=EVENT_COLOURS.get(kind, "grey"), lw=0.8, alpha=0.7)
    for kind, colour in EVENT_COLOURS.items():
        if any(k == kind for _, k, _ in tl.events):
            ax.plot([], [], color=colour, label=f"calibration {kind.replace('_', ' ')}")
    ax.legend(loc="upper right", fontsize=8)
    for a in axes:
        for start, end in rejected:
            a.axvspan(start, end, color="grey", alpha=0.12, lw=0)
    if rejected:
        axes[0].plot([], [], color="grey", alpha=0.3, lw=6, label="field rejected (gyro carries heading)")
        axes[0].legend(loc="upper right", fontsize=8)
    fig.suptitle(title or "headingkit recording", fontsize=11)
    tmp = out.with_name(f".{out.name}.partial.png")
    try:
        fig.savefig(tmp, dpi=110)
        os.replace(tmp, out)
    except OSError as err_:
        tmp.unlink(missing_ok=True)
        raise InputError(f"cannot write {out}: {err_}") from err_
    finally:
        plt.close(fig)
    return out
