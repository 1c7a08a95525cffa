"""The sweep's pictures: a heatmap per metric, one row per cell and one column per estimator.

Each square carries its value; a failed cell is a grey row marked "failed", an estimator
its cell could not score a grey square.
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


def _draw(fig: Any, ax: Any, values: np.ndarray, cells: Sequence[str], estimators: Sequence[str], failed: set[str],
          log_scale: bool, label: str) -> None:
    import matplotlib
    from matplotlib.colors import LogNorm, Normalize
    from matplotlib.ticker import FuncFormatter, NullFormatter

    finite = values[np.isfinite(values)]
    lo, hi = (float(finite.min()), float(finite.max())) if finite.size else (0.0, 1.0)
    if log_scale and lo > 0.0:
        norm = LogNorm(vmin=lo, vmax=max(hi, lo * 1.01))
    else:
        norm = Normalize(vmin=0.0, vmax=max(hi, 1e-9))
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
