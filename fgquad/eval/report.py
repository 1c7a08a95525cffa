"""The comparison report: ``report.md`` with the metrics tables, the plots, the run's
sections (factor graph health, run summary) and a legend; and the same table as plain
text (or a rich Table) for the CLI."""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any, Protocol

import numpy as np

Entry = dict[str, Any]


class RunCounts(Protocol):
    """What the report reads of an estimator's run (``estimators.runner.RunResult``)."""

    n_outputs: int
    summary: dict[str, Any]


def _fmt(x: Any, digits: int) -> str:
    return "–" if x is None else f"{float(x):.{digits}f}"


def _triple(d: dict[str, Any], keys: tuple[str, str, str], digits: int) -> str:
    return " / ".join(_fmt(d[k], digits) for k in keys)


# (header, formatter) per column; one list for the markdown, plain-text and rich tables.
ACCURACY_COLUMNS: list[tuple[str, Callable[[Entry], str]]] = [
    ("ATE RMSE [m]", lambda e: _fmt(e["ate_rmse_m"], 3)),
    ("ATE max [m]", lambda e: _fmt(e["ate_max_m"], 3)),
    ("RPE [%]", lambda e: _fmt(e["rpe_trans_pct"], 2)),
    ("DDT x/y/z [%]", lambda e: _triple(e["ddt_pct"], ("x", "y", "z"), 2)),
    ("RMSE r/p/y [deg]", lambda e: _triple(e["rmse_rpy_deg"], ("roll", "pitch", "yaw"), 2)),
    ("RMSE v [m/s]", lambda e: _fmt(e["rmse_velocity_mps"], 3)),
    ("end xy [m]", lambda e: _fmt(e["end_xy_m"], 3)),
    ("end xy [%]", lambda e: _fmt(e.get("end_xy_pct"), 2)),
    ("end yaw [deg]", lambda e: _fmt(e["end_yaw_deg"], 2)),
    ("end xy, true heading [m]", lambda e: _fmt(e.get("end_xy_heading_corrected_m"), 3)),
    ("NEES pos / rot (3 if honest)", lambda e: " / ".join(_fmt((e.get("nees") or {}).get(k), 2) for k in ("position", "orientation"))),
]
RUNTIME_COLUMNS: list[tuple[str, Callable[[Entry], str]]] = [
    ("rate [Hz]", lambda e: _fmt(e["output_rate_hz"], 1)),
    ("update p50 [ms]", lambda e: _fmt(e["update_ms_p50"], 3)),
    ("update p99 [ms]", lambda e: _fmt(e["update_ms_p99"], 3)),
    ("real-time factor", lambda e: _fmt(e["realtime_factor"], 1)),
]

LEGEND = """\
- **ATE RMSE / max** — absolute trajectory error: distance between estimated and true
  positions after the rigid SE(3) alignment that minimises it (Umeyama, no scale), over
  poses matched within the time tolerance; the same numbers as `evo_ape tum REF EST -a`.
- **RPE** — relative pose error per metre: translation error of the estimated motion over
  consecutive 1 m segments of the estimate's path, RMSE divided by the segment length
  (`evo_rpe tum REF EST --delta 1 --delta_unit m`). Local drift, independent of alignment.
- **DDT x/y/z** — drift per distance travelled (paper eq. 5): after putting the first pose
  on the truth (translation + yaw), the final error on each axis divided by the distance
  travelled, in %.
- **RMSE r/p/y, v** — paper eq. 4: RMSE of the roll, pitch and yaw errors (Euler angles,
  wrapped to ±180°) and of the world-velocity error norm, after the ATE alignment.
- **end xy / end yaw** — horizontal position error and heading change error at the last
  pose after aligning the first pose by translation + yaw (roll and pitch are not aligned:
  gravity makes them observable); `end xy [%]` is end xy / distance travelled. Needs no
  precise timing, so it is the trustworthy number on logs with estimated mocap stamps.
- **end xy, true heading** — the end xy error had the estimate's heading been the truth's
  at every step (each step of its path turned by its yaw error there): the part of the
  end error the translation made (leg speed, side slip). The rest is the heading's: gyro
  bias and scale, which no proprioceptive sensor observes.
- **NEES pos / rot** — normalised estimation error squared of the position and of the
  orientation (3 dof each) under the estimator's own covariance, averaged over the matched
  poses, after the first-pose alignment (translation + yaw, which start at zero error as the
  covariance does): 3 when the covariance is honest, below 3 when it is too wide, above when
  it is too narrow. `–` when the estimator gives no covariance.
- **distance travelled** — horizontal length of the reference path smoothed over 0.1 s.
- **rate, update p50/p99, real-time factor** — estimator output rate, wall time spent per
  output (median, 99th percentile), and log duration / total processing time (> 1 is
  faster than real time).
- **failed** — the estimator's output could not be scored at all (the reason is given
  under the accuracy table); the other estimators are scored as usual, and the plots
  leave it out.
- **–** — not applicable (e.g. no velocity output, less than 1 m travelled)."""


FAILED = "failed"


def _failed(metrics: dict[str, Any]) -> dict[str, str]:
    """name -> reason of the estimators that could not be scored (none in older metrics.json)."""
    return metrics.get("failed") or {}


def _failed_cells(n: int) -> list[str]:
    return [FAILED, *["–"] * (n - 1)]


def _rows(
    metrics: dict[str, Any], columns: list[tuple[str, Callable[[Entry], str]]], with_failed: bool = False
) -> list[list[str]]:
    rows = [[name, *(fmt(entry) for _, fmt in columns)] for name, entry in metrics["estimators"].items()]
    if with_failed:
        rows += [[name, *_failed_cells(len(columns))] for name in _failed(metrics)]
    return rows


def _failed_lines(metrics: dict[str, Any], bold: bool = False) -> list[str]:
    mark = "**" if bold else ""
    return [f"{mark}{name}{mark} {FAILED}, not scored: {reason}" for name, reason in _failed(metrics).items()]


def _markdown_table(headers: list[str], rows: Iterable[list[str]]) -> str:
    lines = ["| " + " | ".join(headers) + " |", "|" + "|".join(["---"] + ["---:"] * (len(headers) - 1)) + "|"]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines)


def _plain_table(headers: list[str], rows: list[list[str]]) -> str:
    widths = [max(len(h), *(len(r[k]) for r in rows)) if rows else len(h) for k, h in enumerate(headers)]
    def line(cells: list[str]) -> str:
        return "  ".join(c.ljust(w) if k == 0 else c.rjust(w) for k, (c, w) in enumerate(zip(cells, widths)))
    return "\n".join([line(headers), "  ".join("-" * w for w in widths), *(line(r) for r in rows)])


def _summary_line(metrics: dict[str, Any]) -> str:
    return (
        f"log: {metrics['log'] or '–'} · duration {_fmt(metrics['duration_s'], 1)} s · "
        f"distance travelled {_fmt(metrics['path_length_m'], 2)} m"
    )


def _transposed(metrics: dict[str, Any]) -> tuple[list[str], list[list[str]]]:
    """One row per metric, one column per estimator: fits a terminal for any number of metrics.
    An estimator that could not be scored gets a column reading ``failed``."""
    names = list(metrics["estimators"])
    entries = [metrics["estimators"][n] for n in names]
    columns = ACCURACY_COLUMNS + RUNTIME_COLUMNS
    failed = [_failed_cells(len(columns)) for _ in _failed(metrics)]
    rows = [[header, *(fmt(e) for e in entries), *(f[k] for f in failed)] for k, (header, fmt) in enumerate(columns)]
    return ["metric", *names, *_failed(metrics)], rows


def format_table(metrics: dict[str, Any]) -> str:
    """The metrics as plain text for a terminal: a summary line, then one row per metric
    and one column per estimator (``failed`` for one that could not be scored), then why
    each failed one failed.

    Args:
        metrics: the output of ``eval.metrics.evaluate``.
    """
    headers, rows = _transposed(metrics)
    text = _summary_line(metrics) + "\n\n" + _plain_table(headers, rows)
    failed = _failed_lines(metrics)
    return text + "\n\n" + "\n".join(failed) if failed else text


def metrics_table(metrics: dict[str, Any]) -> Any:
    """The same table as ``format_table`` as a ``rich.table.Table``."""
    from rich.markup import escape
    from rich.table import Table

    headers, rows = _transposed(metrics)  # escape: "[m]" would be read as rich markup
    caption = "\n".join(_failed_lines(metrics))
    table = Table(title=escape(_summary_line(metrics)), caption=escape(caption) if caption else None)
    table.add_column(escape(headers[0]), no_wrap=True)
    for name in headers[1:]:
        table.add_column(escape(name), justify="right", no_wrap=True)
    for row in rows:
        table.add_row(*(escape(c) for c in row))
    return table


def write_report(
    out_dir: str | Path,
    metrics: dict[str, Any],
    plot_paths: Iterable[str | Path] = (),
    extra_sections: dict[str, str] | None = None,
) -> Path:
    """Write ``report.md`` into ``out_dir``: metrics tables, plots (relative links), legend.

    An estimator under ``metrics["failed"]`` gets a ``failed`` row in the accuracy table
    and its reason below it.

    Args:
        out_dir: the output directory.
        metrics: the output of ``eval.metrics.evaluate``.
        plot_paths: PNGs to embed, in order.
        extra_sections: title -> markdown body, added after the plots (e.g. config, notes).

    Returns:
        The path of ``report.md``.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    parts = [
        f"# fgquad report: {metrics['log'] or 'comparison'}",
        _summary_line(metrics),
        "## Accuracy",
        _markdown_table(["estimator", *(h for h, _ in ACCURACY_COLUMNS)], _rows(metrics, ACCURACY_COLUMNS, with_failed=True)),
    ]
    if _failed(metrics):
        parts.append("\n".join(f"- {line}" for line in _failed_lines(metrics, bold=True)))
    parts += [
        "## Run time",
        _markdown_table(["estimator", *(h for h, _ in RUNTIME_COLUMNS)], _rows(metrics, RUNTIME_COLUMNS)),
    ]
    plots = [Path(p) for p in plot_paths]
    if plots:
        parts.append("## Plots")
        for p in plots:
            rel = Path(os.path.relpath(p.resolve(), out.resolve())).as_posix()
            parts.append(f"![{p.stem}]({rel})")
    for title, body in (extra_sections or {}).items():
        parts += [f"## {title}", body.strip()]
    parts += ["## What the numbers mean", LEGEND]
    target = out / "report.md"
    target.write_text("\n\n".join(parts) + "\n")
    return target


# ----------------------------------------------------------------------------- run sections


def json_default(obj: Any) -> Any:
    """``json.dumps(..., default=json_default)``: numpy scalars and arrays as numbers and lists, the rest as str."""
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    return str(obj)


def run_sections(reader_stats: dict[str, Any], results: Mapping[str, RunCounts]) -> dict[str, str]:
    """The report sections of a run, title -> markdown: ``Factor graph`` (if a graph or
    batch estimator ran) and ``Run summary`` (reader statistics, each estimator's counters).

    Args:
        reader_stats: the log reader's statistics (``LogReader.stats.as_dict()``).
        results: name -> the estimator's run (``RunResult``), in report order.
    """
    sections = {}
    graph = _graph_section(results)
    if graph:
        sections["Factor graph"] = graph
    lines = [f"- reader: {json.dumps(reader_stats, default=json_default)}"]
    for name, res in results.items():
        lines.append(f"- {name}: {res.n_outputs} outputs; {json.dumps(res.summary, default=json_default)}")
    sections["Run summary"] = "\n".join(lines)
    return sections


def _graph_section(results: Mapping[str, RunCounts]) -> str:
    """The smoother's health and cost: fallbacks, update times, keyframes; which outputs are which."""
    rows = []
    for name, res in results.items():
        s = res.summary
        if "smoother_updates" in s:
            rows.append(
                f"| {name} | {s.get('keyframes', 0)} | {s['smoother_updates']} | {s.get('smoother_update_ms_p50', 0):.2f} | "
                f"{s.get('smoother_update_ms_p99', 0):.2f} | {s.get('fallbacks', 0)} {s.get('fallbacks_by_reason', {}) or ''} | "
                f"{s.get('rebuilds', 0)} | {s.get('ekf_outputs_fallback', 0)} |"
            )
        elif "iterations" in s:
            rows.append(f"| {name} | {s.get('keyframes', 0)} | LM: {s['iterations']} iterations, error "
                        f"{s.get('error_initial', 0):.4g} → {s.get('error_final', 0):.4g} | | | | | |")
    if not rows:
        return ""
    head = ("`graph` is the IMU-rate real-time output (the newest smoothed keyframe propagated by the IMU); "
            "`graph_keyframes` the keyframe-rate smoothed trajectory (each keyframe as last estimated, up to the lag after it); "
            "`batch` the full-batch re-optimisation.\n\n"
            "| estimator | keyframes | smoother updates | update p50 [ms] | update p99 [ms] | fallbacks | rebuilds | EKF outputs while falling back |\n"
            "|---|---|---|---|---|---|---|---|")
    return "\n".join([head, *rows])
