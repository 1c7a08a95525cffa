"""The sweep's pictures, per metric (ATE, end yaw): a heatmap with one row per cell and one
column per estimator, and a panel per estimator with the axes laid out (the last axis across,
the others down, the mean over the seeds in each square).

Each square carries its value; a failed cell is grey and marked "failed" (across the
panels: a "*" where some of its seeds failed), an estimator its cell could not score grey.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

HEATMAPS = {  # file stem -> (metric key, scale, title, unit, log colour scale)
    "ate_heatmap": ("ate_rmse_m", 100.0, "ATE RMSE", "cm", True),
    "end_yaw_heatmap": ("end_yaw_deg", 1.0, "end yaw error", "°", False),
}


def plot_heatmaps(table: list[dict[str, Any]], cells: Sequence[str], estimators: Sequence[str], out_dir: Path) -> list[Path]:
    """``ate_heatmap.png`` and ``end_yaw_heatmap.png`` in ``out_dir``; returns the files written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not cells or not estimators:
        return []
    failed = {r["cell"] for r in table if r["status"] != "ok" and not r["estimator"]}
    paths = []
    for stem, (key, scale, title, unit, log_scale) in HEATMAPS.items():
        values = np.full((len(cells), len(estimators)), np.nan)
        for r in table:
            v = r.get(key)
            if r["status"] == "ok" and r["cell"] in cells and r["estimator"] in estimators and _finite(v):
                values[cells.index(r["cell"]), estimators.index(r["estimator"])] = abs(v) * scale
        fig, ax = plt.subplots(figsize=(1.6 + 1.1 * len(estimators), 1.2 + 0.32 * len(cells)))
        _draw(fig, ax, values, cells, estimators, failed, log_scale, f"{title} [{unit}]")
        ax.set_title(f"{title} per cell and estimator [{unit}]", fontsize=10)
        fig.tight_layout()
        path = out_dir / f"{stem}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths.append(path)
    return paths


def plot_facets(table: list[dict[str, Any]], axes: dict[str, list[str]], estimators: Sequence[str], out_dir: Path) -> list[Path]:
    """``ate_by_axes.png`` and ``end_yaw_by_axes.png``: per estimator a panel, the last axis across,
    the product of the others down, the mean over the seeds (and over the cells sharing labels).

    Args:
        table: the sweep's rows.
        axes: axis -> its labels in the grid's order, without the seed.
        estimators: the panels, in order.
        out_dir: where the files go.
    """
    import itertools

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FuncFormatter

    names = list(axes)
    if not names or not estimators:
        return []
    across, down = names[-1], names[:-1]
    rows = [tuple(combo) for combo in itertools.product(*(axes[a] for a in down))]
    cols = axes[across]
    paths = []
    for stem, (key, scale, title, unit, log_scale) in HEATMAPS.items():
        sums: dict[tuple[Any, ...], list[float]] = {}
        failures: dict[tuple[Any, ...], int] = {}
        for r in table:
            if any(r.get(a, "") == "" for a in names):
                continue  # a log cell without the grid's labels
            where = (tuple(r[a] for a in down), r[across])
            if r["status"] != "ok" and not r["estimator"]:
                failures[where] = failures.get(where, 0) + 1
            elif r["status"] == "ok" and _finite(r.get(key)):
                sums.setdefault((*where, r["estimator"]), []).append(abs(r[key]) * scale)
        grids = np.full((len(estimators), len(rows), len(cols)), np.nan)
        for (row, col, est), vals in sums.items():
            if row in rows and col in cols and est in estimators:
                grids[estimators.index(est), rows.index(row), cols.index(col)] = float(np.mean(vals))
        fig, panels = plt.subplots(1, len(estimators), figsize=(1.6 + (0.9 + 0.55 * len(cols)) * len(estimators),
                                                                1.4 + 0.3 * len(rows)), squeeze=False)
        norm = _norm(grids, log_scale)
        cmap = matplotlib.colormaps["viridis"].with_extremes(bad="#d0d0d0")
        for k, (ax, est) in enumerate(zip(panels[0], estimators)):
            image = ax.imshow(np.ma.masked_invalid(grids[k]), cmap=cmap, norm=norm, aspect="auto")
            for i, row in enumerate(rows):
                for j, col in enumerate(cols):
                    v, bad = grids[k, i, j], failures.get((row, col), 0)
                    text = (_short(v) + ("*" if bad else "")) if np.isfinite(v) else ("failed" if bad else "")
                    color = "#a00000" if not np.isfinite(v) else ("white" if norm(v) < 0.6 else "black")
                    ax.text(j, i, text, ha="center", va="center", fontsize=7, color=color)
            ax.set_title(est, fontsize=9)
            ax.set_xticks(range(len(cols)), cols, fontsize=7)
            ax.set_xlabel(across, fontsize=8)
            ax.set_yticks(range(len(rows)), ["-".join(r) for r in rows] if k == 0 else [], fontsize=7)
        bar = fig.colorbar(image, ax=list(panels[0]), label=f"{title} [{unit}]", fraction=0.02, pad=0.01)
        bar.ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
        fig.suptitle(f"{title} [{unit}], mean over the seeds" + (" (*: some seeds failed)" if failures else ""), fontsize=10)
        path = out_dir / f"{stem.replace('_heatmap', '')}_by_axes.png"
        fig.savefig(path, dpi=110, bbox_inches="tight")
        plt.close(fig)
        paths.append(path)
    return paths


def _norm(values: np.ndarray, log_scale: bool) -> Any:
    from matplotlib.colors import LogNorm, Normalize

    finite = values[np.isfinite(values)]
    lo, hi = (float(finite.min()), float(finite.max())) if finite.size else (0.0, 1.0)
    if log_scale and lo > 0.0:
        return LogNorm(vmin=lo, vmax=max(hi, lo * 1.01))
    return Normalize(vmin=0.0, vmax=max(hi, 1e-9))


def _draw(fig: Any, ax: Any, values: np.ndarray, cells: Sequence[str], estimators: Sequence[str], failed: set[str],
          log_scale: bool, label: str) -> None:
    import matplotlib
    from matplotlib.ticker import FuncFormatter, NullFormatter

    finite = values[np.isfinite(values)]
    lo, hi = (float(finite.min()), float(finite.max())) if finite.size else (0.0, 1.0)
    norm = _norm(values, log_scale)
    cmap = matplotlib.colormaps["viridis"].with_extremes(bad="#d0d0d0")
    image = ax.imshow(np.ma.masked_invalid(values), cmap=cmap, norm=norm, aspect="auto")
    bar = fig.colorbar(image, ax=ax, label=label, fraction=0.05, pad=0.02)
    plain = FuncFormatter(lambda v, _: f"{v:g}")
    bar.ax.yaxis.set_major_formatter(plain)
    bar.ax.yaxis.set_minor_formatter(plain if log_scale and hi / max(lo, 1e-12) < 20 else NullFormatter())
    for i, cell in enumerate(cells):
        for j in range(len(estimators)):
            v = values[i, j]
            if np.isfinite(v):
                dark = norm(v) < 0.6
                ax.text(j, i, _short(v), ha="center", va="center", fontsize=7, color="white" if dark else "black")
            elif cell in failed and j == 0:
                ax.text((len(estimators) - 1) / 2, i, "failed", ha="center", va="center", fontsize=7, color="#a00000")
    ax.set_xticks(range(len(estimators)), list(estimators), rotation=30, ha="right", fontsize=8)
    ax.set_yticks(range(len(cells)), list(cells), fontsize=7)


def _short(v: float) -> str:
    return f"{v:.2f}" if v < 10 else f"{v:.1f}" if v < 100 else f"{v:.0f}"


def _finite(value: Any) -> bool:
    return isinstance(value, (int, float)) and math.isfinite(value)
