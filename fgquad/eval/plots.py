"""PNG plots of a comparison: states over time (paper Fig. 18), metric bars (Fig. 17), xy paths.

Figures are built with matplotlib's object API (``matplotlib.figure.Figure``, rendered by
Agg), so nothing here touches pyplot's global state or needs a display. Estimates are
shown after the ATE's SE(3) alignment unless stated otherwise; one that cannot be aligned
(no overlap with the reference) is left out with a warning.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from fgquad.errors import EvalError
from fgquad.eval.metrics import RPY, align_trajectory, euler_rpy_deg, wrap_deg
from fgquad.trajectory import Trajectory

log = logging.getLogger(__name__)

TRUTH_STYLE = {"color": "black", "linewidth": 1.0, "linestyle": "--", "zorder": 3, "label": "truth"}


def _aligned(reference: Trajectory, estimates: dict[str, Trajectory], method: str, max_diff_s: float) -> dict[str, Trajectory]:
    out = {}
    for name, est in estimates.items():
        try:
            out[name] = align_trajectory(reference, est, method, max_diff_s, name=name)
        except EvalError as exc:
            log.warning("plots: leaving out %s (%s)", name, exc)
    return out


def _save(fig: Figure, out_dir: str | Path, filename: str) -> Path:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    target = out / filename
    fig.savefig(target, dpi=110)
    return target


def _rpy_near_truth(reference: Trajectory, traj: Trajectory, ref_rpy_unwrapped: np.ndarray) -> np.ndarray:
    """Euler angles of ``traj`` [deg], shifted by multiples of 360° to lie next to the truth's."""
    rpy = euler_rpy_deg(traj.orientations_quat_xyzw)
    truth = np.column_stack([np.interp(traj.timestamps_s, reference.timestamps_s, ref_rpy_unwrapped[:, k]) for k in range(3)])
    return truth + wrap_deg(rpy - truth)


def _limits(values: np.ndarray, margin_m: float) -> tuple[float, float]:
    """The range of ``values`` widened by a margin and by half its own span."""
    lo, hi = float(np.nanmin(values)), float(np.nanmax(values))
    pad = margin_m + 0.5 * (hi - lo)
    return lo - pad, hi + pad


def plot_states_over_time(
    reference: Trajectory,
    estimates: dict[str, Trajectory],
    out_dir: str | Path,
    max_diff_s: float = 0.01,
    filename: str = "states.png",
) -> Path:
    """Position x/y/z [m] and roll/pitch/yaw [deg] of every estimate and the truth over time.

    Estimates are put on the truth by their first pose (translation + yaw), as the end
    drift and the orientation RMSE are computed, so the drift shows growing over time.
    Position axes are limited to the truth's range plus a margin: a diverging estimate
    leaves the plot instead of flattening the others.

    Args:
        reference: ground truth.
        estimates: name -> trajectory.
        out_dir: directory for the PNG.
        max_diff_s: association tolerance for the alignment [s].
        filename: PNG name.

    Returns:
        The PNG path.
    """
    aligned = _aligned(reference, estimates, "first_pose", max_diff_s)
    t0 = reference.timestamps_s[0]
    ref_rpy = np.rad2deg(np.unwrap(np.deg2rad(euler_rpy_deg(reference.orientations_quat_xyzw)), axis=0))
    fig = Figure(figsize=(12, 9), layout="constrained")
    axes = fig.subplots(3, 2, sharex=True)
    for k, axis in enumerate("xyz"):
        ax = axes[k, 0]
        ax.plot(reference.timestamps_s - t0, reference.positions_xyz[:, k], **TRUTH_STYLE)
        for name, traj in aligned.items():
            ax.plot(traj.timestamps_s - t0, traj.positions_xyz[:, k], linewidth=1.0, label=name)
        ax.set_ylim(*_limits(reference.positions_xyz[:, k], margin_m=0.5))
        ax.set_ylabel(f"{axis} [m]")
    for k, angle in enumerate(RPY):
        ax = axes[k, 1]
        ax.plot(reference.timestamps_s - t0, ref_rpy[:, k], **TRUTH_STYLE)
        for name, traj in aligned.items():
            ax.plot(traj.timestamps_s - t0, _rpy_near_truth(reference, traj, ref_rpy)[:, k], linewidth=1.0, label=name)
        ax.set_ylabel(f"{angle} [deg]")
    for ax in axes[-1]:
        ax.set_xlabel("time [s]")
    for ax in axes.flat:
        ax.grid(True, alpha=0.3)
    axes[0, 0].legend(loc="best", fontsize="small")
    fig.suptitle("Estimates (first pose aligned: translation + yaw) against ground truth")
    return _save(fig, out_dir, filename)


def _value(x: Any) -> float:
    return float(x) if x is not None else np.nan


def _grouped_bars(ax: Any, names: list[str], groups: dict[str, list[float]], ylabel: str, title: str) -> None:
    width = 0.8 / max(len(names), 1)
    x = np.arange(len(groups))
    for i, name in enumerate(names):
        values = [groups[g][i] for g in groups]
        ax.bar(x + (i - (len(names) - 1) / 2) * width, values, width, label=name)
    ax.set_xticks(x, list(groups))
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(True, axis="y", alpha=0.3)


def plot_metric_bars(metrics: dict[str, Any], out_dir: str | Path, filename: str = "metrics_bars.png") -> Path:
    """Bar charts per estimator: DDT x/y/z [%], RMSE roll/pitch/yaw [deg], RMSE velocity [m/s].

    Args:
        metrics: the output of ``evaluate`` (metrics.json); ``None`` values are not drawn.
        out_dir: directory for the PNG.
        filename: PNG name.

    Returns:
        The PNG path.
    """
    est = metrics["estimators"]
    names = list(est)
    ddt = {a: [_value(est[n]["ddt_pct"][a]) for n in names] for a in "xyz"}
    rpy = {a: [_value(est[n]["rmse_rpy_deg"][a]) for n in names] for a in RPY}
    vel = {"velocity": [_value(est[n]["rmse_velocity_mps"]) for n in names]}
    fig = Figure(figsize=(13, 4.5), layout="constrained")
    axes = fig.subplots(1, 3, width_ratios=[3, 3, 1.4])
    _grouped_bars(axes[0], names, ddt, "DDT [%]", "drift per distance travelled (eq. 5)")
    _grouped_bars(axes[1], names, rpy, "RMSE [deg]", "orientation RMSE (eq. 4)")
    _grouped_bars(axes[2], names, vel, "RMSE [m/s]", "velocity RMSE (eq. 4)")
    if names:
        axes[0].legend(loc="best", fontsize="small")
    return _save(fig, out_dir, filename)


def plot_xy_paths(
    reference: Trajectory,
    estimates: dict[str, Trajectory],
    out_dir: str | Path,
    max_diff_s: float = 0.01,
    alignment: str = "se3",
    filename: str = "xy_path.png",
) -> Path:
    """The xy path of every estimate and the truth, equal axes.

    Args:
        alignment: ``"se3"`` (as the ATE) or ``"first_pose"`` (translation + yaw of the
            first pose, as the end drift: shows the drift growing along the path).

    Returns:
        The PNG path.
    """
    aligned = _aligned(reference, estimates, alignment, max_diff_s)
    fig = Figure(figsize=(7, 7), layout="constrained")
    ax = fig.subplots()
    ax.plot(reference.positions_xyz[:, 0], reference.positions_xyz[:, 1], **TRUTH_STYLE)
    ax.plot(*reference.positions_xyz[0, :2], "ko", markersize=5)
    for name, traj in aligned.items():
        ax.plot(traj.positions_xyz[:, 0], traj.positions_xyz[:, 1], linewidth=1.0, label=name)
    (x0, x1), (y0, y1) = (_limits(reference.positions_xyz[:, k], margin_m=1.0) for k in (0, 1))
    half = 0.5 * max(x1 - x0, y1 - y0)
    ax.set_xlim(0.5 * (x0 + x1) - half, 0.5 * (x0 + x1) + half)
    ax.set_ylim(0.5 * (y0 + y1) - half, 0.5 * (y0 + y1) + half)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize="small")
    ax.set_title(f"xy path ({'SE(3)-aligned' if alignment == 'se3' else 'first pose aligned'}); dot: start")
    return _save(fig, out_dir, filename)


def plot_all(
    reference: Trajectory,
    estimates: dict[str, Trajectory],
    metrics: dict[str, Any],
    out_dir: str | Path,
    max_diff_s: float = 0.01,
) -> list[Path]:
    """All three figures into ``out_dir``: states over time, metric bars, xy paths.

    Returns:
        The PNG paths, in that order.
    """
    return [
        plot_states_over_time(reference, estimates, out_dir, max_diff_s),
        plot_metric_bars(metrics, out_dir),
        plot_xy_paths(reference, estimates, out_dir, max_diff_s),
    ]
