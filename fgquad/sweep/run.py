"""``run_sweep``: every cell of a grid simulated, run and scored on the engine, then one table.

It reads like its table of contents; the stages are private functions below.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fgquad.errors import EstimatorError
from fgquad.sweep.cell import CellResult, cell_config, failed, walking_duration_s
from fgquad.sweep.grid import Grid, load_grid
from fgquad.sweep.table import markdown, pivot_markdown, rows, write_csv

OnResult = Callable[[CellResult, int, int], None]  # (result, cells done, cells in all)


@dataclass
class SweepResult:
    """The sweep's outcome: every cell's result in grid order, the table, the files written."""

    grid: Grid
    estimators: list[str]
    results: list[CellResult]
    table: list[dict[str, Any]]
    wall_s: float
    files: list[Path]
    interrupted: bool = False

    @property
    def failed(self) -> list[CellResult]:
        return [r for r in self.results if r.status != "ok"]


def run_sweep(
    grid_path: str | Path,
    out_dir: str | Path,
    estimators: list[str] | None = None,
    address: str | None = None,
    workers: int | None = None,
    keep_logs: bool | None = None,
    on_result: OnResult | None = None,
) -> SweepResult:
    """Simulate, run and score every cell of a grid; write the cells' folders, the table and the plots.

    Args:
        grid_path: the grid YAML (docs/sweep.md).
        out_dir: ``cells/<name>/`` (metrics.json, config.yaml, report.md, cell.json), ``summary.csv``,
            ``summary.md`` and the heatmaps go here.
        estimators: estimator names (default: the grid's).
        address: a Dask scheduler (``tcp://host:8786``); None: a local cluster.
        workers: local worker processes (default: the cores).
        keep_logs: keep each simulated ``log.mcap`` in its cell's folder (default: the grid's ``keep_logs``).
        on_result: called as each cell completes (progress).

    An interrupt (SIGINT, or SIGTERM under the CLI) stops the engine; the cells done by then
    are written as usual, the others as failed "interrupted: not run" (``SweepResult.interrupted``).

    Raises:
        GridError: a grid that cannot be read or expanded. EstimatorError: an unknown estimator.
    """
    t0 = time.perf_counter()
    out = Path(out_dir)
    grid = load_grid(grid_path)
    names = list(estimators or grid.config.estimators)
    jobs, results = _resolve(grid, names)
    progress = _Counter(len(grid.cells), on_result)
    for res in results:
        progress(res)
    interrupted = _run(jobs, names, address, workers, grid.config.keep_logs if keep_logs is None else keep_logs, progress,
                       results)
    done = {r.name for r in results}
    results += [CellResult(name, "failed", "interrupted: not run") for name, *_ in jobs if name not in done]
    order = {c.name: i for i, c in enumerate(grid.cells)}
    results.sort(key=lambda r: order[r.name])
    _write_cells(out, grid, results)
    table = rows(results, grid.axis_names, {c.name: c.labels for c in grid.cells})
    wall_s = time.perf_counter() - t0
    files = _write_summary(out, grid, names, results, table, wall_s)
    return SweepResult(grid, names, results, table, wall_s, files, interrupted)


def _resolve(grid: Grid, names: list[str]) -> tuple[list[tuple[str, dict[str, Any], str | None, float]], list[CellResult]]:
    """Each cell's config built on the driver: jobs for the engine, and the cells whose config fails."""
    from fgquad.estimators.base import load_all

    jobs, bad = [], []
    variants: set[str] = set()
    for spec in grid.cells:
        try:
            config = cell_config(spec, grid.config.duration.tail_s)
            length_s = walking_duration_s(config, 0.0) if spec.log is None else 0.0
        except Exception as exc:  # noqa: BLE001 - a config the cell cannot have (unknown key, walk with too short a stance)
            bad.append(failed(spec.name, exc))
            continue
        variants |= set(config.variants)
        jobs.append((spec.name, config.model_dump(mode="json"), spec.log, length_s))
    known = [*load_all(), *sorted(variants)]
    unknown = [n for n in names if n not in known]
    if unknown:
        raise EstimatorError(f"unknown estimator '{unknown[0]}' (registered: {', '.join(known)})")
    return jobs, bad


class _Counter:
    """Calls ``on_result(result, done, total)`` as cells complete."""

    def __init__(self, total: int, on_result: OnResult | None) -> None:
        self.total, self.done, self.on_result = total, 0, on_result

    def __call__(self, res: CellResult) -> None:
        self.done += 1
        if self.on_result is not None:
            self.on_result(res, self.done, self.total)


def _run(jobs: list[tuple[str, dict[str, Any], str | None, float]], names: list[str], address: str | None,
         workers: int | None, keep_logs: bool, progress: Callable[[CellResult], None], results: list[CellResult]) -> bool:
    """The jobs on the engine, each result appended to ``results`` as it comes; True if interrupted."""
    from fgquad.sweep.engine import cluster, map_cells

    if not jobs:
        return False
    try:
        with cluster(address, workers) as client:
            for res in map_cells(client, jobs, names, keep_logs):
                results.append(res)
                progress(res)
    except KeyboardInterrupt:
        return True
    return False


def _write_cells(out: Path, grid: Grid, results: list[CellResult]) -> None:
    """``cells/<name>/``: the files the worker wrote, and ``cell.json`` (labels, status, error, timing)."""
    labels = {c.name: c.labels for c in grid.cells}
    for res in results:
        folder = out / "cells" / res.name
        folder.mkdir(parents=True, exist_ok=True)
        for name, data in res.files.items():
            (folder / name).write_bytes(data)
        res.files = {}
        info = {"name": res.name, "labels": labels.get(res.name, {}), "status": res.status, "error": res.error,
                "wall_s": res.wall_s, "sim": res.sim}
        (folder / "cell.json").write_text(json.dumps(info, indent=2) + "\n")
        if res.detail:
            (folder / "error.txt").write_text(res.detail)


def _write_summary(out: Path, grid: Grid, names: list[str], results: list[CellResult], table: list[dict[str, Any]],
                   wall_s: float) -> list[Path]:
    from fgquad.sweep.grid import SEED_AXIS
    from fgquad.sweep.plots import plot_facets, plot_heatmaps

    scored = list(dict.fromkeys(r["estimator"] for r in table if r["status"] == "ok"))
    estimators = [n for n in names if n in scored] + [n for n in scored if n not in names]
    axes = {a: list(labels) for a, labels in grid.config.axes.items() if a != SEED_AXIS}
    plots = [*plot_facets(table, axes, estimators, out), *plot_heatmaps(table, [r.name for r in results], estimators, out)]
    files = [write_csv(out / "summary.csv", table), *plots]
    bad = [r for r in results if r.status != "ok"]
    text = [f"# Sweep: {grid.path.name}\n",
            (f"{len(results)} cells ({len(results) - len(bad)} ok, {len(bad)} failed) × {len(names)} estimators "
             f"({', '.join(names)}) in {wall_s:.0f} s.\n")]
    if bad:
        text += ["## Failed cells\n", *(f"- **{r.name}**: {r.error}" for r in bad), ""]
    text += ["## ATE RMSE [cm] (best of each cell in bold)\n", pivot_markdown(table, "ate_rmse_m", 100.0, 2, estimators, check_ekf=True),
             "## End yaw [°]\n", pivot_markdown(table, "end_yaw_deg", 1.0, 2, estimators)]
    text += [f"![{p.stem}]({p.name})\n" for p in plots]
    text += ["## Every cell and estimator\n", markdown(table, grid.axis_names)]
    md = out / "summary.md"
    md.write_text("\n".join(text))
    return [*files, md]
