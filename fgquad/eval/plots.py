"""PNG plots of a comparison: xy paths, errors over time (paper Fig. 18), metric bars (Fig. 17).

Figures are built with matplotlib's object API (``matplotlib.figure.Figure``, rendered by
Agg), so nothing here touches pyplot's global state or needs a display. Estimates are
shown after the alignment the metrics use (stated in each title); one that cannot be
aligned (no overlap with the reference, degenerate) is left out with a warning.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from fgquad.errors import EvalError
from fgquad.eval.error_series import PoseErrors, pose_errors
from fgquad.eval.metrics import AXES, RPY, align_trajectory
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


def _limits(values: np.ndarray, margin_m: float) -> tuple[float, float]:
    """The range of ``values`` widened by a margin and by half its own span."""
    lo, hi = float(np.nanmin(values)), float(np.nanmax(values))
    pad = margin_m + 0.5 * (hi - lo)
    return lo - pad, hi + pad


def _errors(reference: Trajectory, estimates: dict[str, Trajectory], max_diff_s: float) -> dict[str, PoseErrors]:
    out = {}
    for name, est in estimates.items():
        try:
            out[name] = pose_errors(reference, est, max_diff_s, "first_pose", name)
        except EvalError as exc:
            log.warning("plots: leaving out %s (%s)", name, exc)
    return out


def error_axis_limit(series: list[np.ndarray], spread: float = 10.0) -> tuple[float | None, list[int]]:
    """A symmetric y-limit for error curves that a diverging estimate does not flatten.

    The scale is set by the estimates whose 99th-percentile |error| is within ``spread``
    times the smallest one's; the others leave the plot.

    Args:
        series: one error series per estimate (any unit).
        spread: how many times the best estimate's error still sets the scale.

    Returns:
        The limit (None: let matplotlib choose, all errors being zero) and the indices of
        the series that go off the scale.
    """
    p99 = [float(np.nanpercentile(np.abs(e), 99)) if len(e) else 0.0 for e in series]
    positive = [v for v in p99 if v > 1e-9]  # an exact estimate (synthetic tests) sets no scale
    if not positive:
        return None, []
    cap = spread * min(positive)
    limit = 1.2 * max(v for v in p99 if v <= cap)
    return limit, [k for k, v in enumerate(p99) if v > cap]


def _error_panel(ax: Any, ylabel: str, curves: dict[str, tuple[np.ndarray, np.ndarray]]) -> None:
    """One error axis: the truth as the zero line, one curve per estimate, a shared scale."""
    ax.axhline(0.0, **{**TRUTH_STYLE, "linestyle": "-"})
    for name, (t, e) in curves.items():
        ax.plot(t, e, linewidth=1.0, label=name)
    limit, off = error_axis_limit([e for _, e in curves.values()])
    if limit is not None:
        ax.set_ylim(-limit, limit)
    if off:
        names = ", ".join(list(curves)[k] for k in off)
        ax.text(0.01, 0.97, f"off scale: {names}", transform=ax.transAxes, va="top", fontsize="small")
    ax.set_ylabel(ylabel)
    ax.grid(True, alpha=0.3)


def plot_errors_over_time(
    reference: Trajectory,
    estimates: dict[str, Trajectory],
    out_dir: str | Path,
    max_diff_s: float = 0.01,
    filename: str = "errors.png",
) -> Path:
    """Position error per axis [m] and roll/pitch/yaw error [deg] of every estimate over time.

    Errors are estimate − truth at the associated pose pairs after the first-pose
    alignment (translation + yaw), as DDT, end drift and the orientation RMSE are
    computed (:func:`fgquad.eval.error_series.pose_errors`): the drift grows from zero,
    and the last position error is the end drift. Angles are wrapped to ±180°. Each
    axis is scaled by the estimates that agree to within 10× (:func:`error_axis_limit`);
    one that diverges leaves the plot and is named on it.

    Args:
        reference: ground truth.
        estimates: name -> trajectory.
        out_dir: directory for the PNG.
        max_diff_s: association tolerance [s].
        filename: PNG name.

    Returns:
        The PNG path.
    """
    errors = _errors(reference, estimates, max_diff_s)
    t0 = reference.timestamps_s[0]
    fig = Figure(figsize=(12, 9), layout="constrained")
    axes = fig.subplots(3, 2, sharex=True)
    for k, axis in enumerate(AXES):
        curves = {n: (e.timestamps_s - t0, e.position_xyz_m[:, k]) for n, e in errors.items()}
        _error_panel(axes[k, 0], f"{axis} error [m]", curves)
    for k, angle in enumerate(RPY):
        curves = {n: (e.timestamps_s - t0, e.rpy_deg[:, k]) for n, e in errors.items()}
        _error_panel(axes[k, 1], f"{angle} error [deg]", curves)
    for ax in axes[-1]:
        ax.set_xlabel("time [s]")
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncols=len(labels), fontsize="small")
    fig.suptitle("Errors against ground truth (estimate − truth; first pose aligned: translation + yaw)")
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
    """All three figures into ``out_dir``: xy paths, errors over time, metric bars.

    Returns:
        The PNG paths, in that order.
    """
    return [
        plot_xy_paths(reference, estimates, out_dir, max_diff_s),
        plot_errors_over_time(reference, estimates, out_dir, max_diff_s),
        plot_metric_bars(metrics, out_dir),
    ]
