"""The sweep's table: one row per cell and estimator, written as ``summary.csv`` and ``summary.md``.

A failed cell is one row with its error; an estimator its cell ran but could not score is
a row of its own with the reason. ``le_ekf`` says whether the estimator's ATE is at most
the ekf's in the same cell (the "graph <= ekf?" check).
"""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from fgquad.sweep.cell import CellResult

METRIC_COLUMNS = ("ate_rmse_m", "ate_max_m", "end_xy_m", "end_yaw_deg", "nees_position", "nees_orientation",
                  "realtime_factor")
RUN_COLUMNS = ("speed_mps", "path_m", "duration_s", "cell_wall_s")


def rows(results: Sequence[CellResult], axis_names: Sequence[str], labels: dict[str, dict[str, str]]) -> list[dict[str, Any]]:
    """The table's rows, cells in the order given, estimators in each cell's metrics order.

    Args:
        results: the cells' results.
        axis_names: the grid's axes (columns after ``cell``).
        labels: cell name -> its labels.
    """
    out: list[dict[str, Any]] = []
    for res in results:
        head = {"cell": res.name, **{a: labels.get(res.name, {}).get(a, "") for a in axis_names}}
        run = {"speed_mps": res.sim.get("speed_mps"), "path_m": res.metrics.get("path_length_m"),
               "duration_s": _round(res.metrics.get("duration_s"), 3), "cell_wall_s": round(res.wall_s, 2)}
        if res.status != "ok":
            out.append({**head, "estimator": "", **dict.fromkeys(METRIC_COLUMNS), "le_ekf": None, **run,
                        "status": "failed", "error": res.error})
            continue
        scored = res.metrics.get("estimators", {})
        ekf_ate = scored.get("ekf", {}).get("ate_rmse_m")
        for name, m in scored.items():
            nees = m.get("nees") or {}
            values = {"ate_rmse_m": m.get("ate_rmse_m"), "ate_max_m": m.get("ate_max_m"), "end_xy_m": m.get("end_xy_m"),
                      "end_yaw_deg": m.get("end_yaw_deg"), "nees_position": nees.get("position"),
                      "nees_orientation": nees.get("orientation"), "realtime_factor": m.get("realtime_factor") or None}  # 0: derived, no time of its own
            le_ekf = None if name == "ekf" or ekf_ate is None else bool(m["ate_rmse_m"] <= ekf_ate)
            out.append({**head, "estimator": name, **values, "le_ekf": le_ekf, **run, "status": "ok", "error": ""})
        for name, reason in (res.metrics.get("failed") or {}).items():
            out.append({**head, "estimator": name, **dict.fromkeys(METRIC_COLUMNS), "le_ekf": None, **run,
                        "status": "failed", "error": f"not scored: {reason}"})
    return out


def write_csv(path: Path, table: list[dict[str, Any]]) -> Path:
    """``summary.csv``: every column, numbers unrounded, empty where there is none."""
    if not table:
        path.write_text("")
        return path
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(table[0]))
        writer.writeheader()
        for row in table:
            writer.writerow({k: "" if v is None else v for k, v in row.items()})
    return path


def markdown(table: list[dict[str, Any]], axis_names: list[str]) -> str:
    """The long table in Markdown: ATE and end xy in cm, angles in degrees, NEES and real-time factor."""
    head = ["cell", *axis_names, "estimator", "ATE [cm]", "ATE max [cm]", "end xy [cm]", "end yaw [°]",
            "NEES pos", "NEES rot", "real time [x]", "≤ ekf", "speed [m/s]", "status"]
    align = ["---"] * (len(axis_names) + 2) + ["---:"] * 7 + ["---", "---:", "---"]
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join(align) + "|"]
    for r in table:
        cells = [r["cell"], *(str(r[a]) for a in axis_names), f"`{r['estimator']}`" if r["estimator"] else "",
                 _num(r["ate_rmse_m"], 100, 2), _num(r["ate_max_m"], 100, 2), _num(r["end_xy_m"], 100, 2),
                 _num(r["end_yaw_deg"], 1, 2), _num(r["nees_position"], 1, 2), _num(r["nees_orientation"], 1, 2),
                 _num(r["realtime_factor"], 1, 1), _check(r["le_ekf"]), _num(r["speed_mps"], 1, 2),
                 r["status"] if r["status"] == "ok" else f"**failed**: {_escape(r['error'])}"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def pivot_markdown(table: list[dict[str, Any]], key: str, scale: float, digits: int, estimators: Sequence[str],
                   check_ekf: bool = False) -> str:
    """One row per cell, one column per estimator (``key`` times ``scale``, the best in bold), and with
    ``check_ekf`` whether the graph's ATE is at most the ekf's where both ran."""
    by_cell: dict[str, dict[str, Any]] = {}
    for r in table:
        if r["status"] == "ok":
            by_cell.setdefault(r["cell"], {})[r["estimator"]] = r
    check = check_ekf and "graph" in estimators and "ekf" in estimators
    head = ["cell", *(f"`{e}`" for e in estimators), *(["graph ≤ ekf"] if check else [])]
    lines = ["| " + " | ".join(head) + " |", "|---|" + "---:|" * len(estimators) + ("---|" if check else "")]
    for cell, row in by_cell.items():
        values = [_num(row[e][key], scale, digits) if e in row else "" for e in estimators]
        best = _best(row, key, estimators)
        values = [f"**{v}**" if e == best else v for e, v in zip(estimators, values)]
        extra = [_check(row["graph"]["le_ekf"]) if "graph" in row else ""] if check else []
        lines.append("| " + " | ".join([cell, *values, *extra]) + " |")
    return "\n".join(lines) + "\n"


def _round(value: Any, digits: int) -> Any:
    return round(value, digits) if _finite(value) else value


def _best(row: dict[str, Any], key: str, estimators: Sequence[str]) -> str | None:
    values = {e: abs(row[e][key]) for e in estimators if e in row and _finite(row[e][key])}
    return min(values, key=values.__getitem__) if values else None


def _finite(value: Any) -> bool:
    return isinstance(value, (int, float)) and math.isfinite(value)


def _num(value: Any, scale: float, digits: int) -> str:
    return f"{value * scale:.{digits}f}" if _finite(value) else ""


def _check(value: bool | None) -> str:
    return "" if value is None else ("yes" if value else "no")


def _escape(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")
