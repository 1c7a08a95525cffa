"""One sweep cell: its resolved config and its job (simulate, run, score), as a worker runs it.

``cell_config`` builds the config on the driver (a config error fails the cell there, by
name, before any work); ``run_cell`` runs on a worker from the config's plain dict and
returns every file it wrote as bytes, so the workers need no folder shared with the driver.
"""

from __future__ import annotations

import tempfile
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fgquad.config import FgquadConfig, deep_merge, load_config
from fgquad.sweep.grid import CellSpec

# under every cell, below the grid's own overrides: a sweep writes no per-cell plots unless asked
SWEEP_DEFAULTS: dict[str, Any] = {"eval": {"plots": False}}


@dataclass
class CellResult:
    """What a cell gave: ``status`` "ok" or "failed" (with ``error``, one line, and ``detail``, the traceback).

    ``metrics`` is compare's metrics.json; ``files`` maps file names of the cell's folder to their bytes.
    """

    name: str
    status: str
    error: str = ""
    detail: str = ""
    metrics: dict[str, Any] = field(default_factory=dict)
    sim: dict[str, Any] = field(default_factory=dict)
    wall_s: float = 0.0
    files: dict[str, bytes] = field(default_factory=dict)


def walking_duration_s(config: FgquadConfig, tail_s: float) -> float:
    """The log length a cell needs: standing, the path at its speed with the ramps, the last steps, a tail [s].

    standing_s + length / rate + the stop ramp + two gait cycles + ``tail_s`` standing still,
    which the end-drift metrics read. The gait ends when every foot has landed once more after
    the base stops: the first foot within a cycle, the others up to a cycle after it.
    """
    from fgquad.sim.path import make_path
    from fgquad.sim.simulator import RAMP_S

    sim = config.sim
    path, rate = make_path(sim.path)
    return sim.standing_s + path.length / rate + RAMP_S + 2.0 * (sim.gait.swing_s + sim.gait.stance_s) + tail_s


def cell_config(spec: CellSpec, tail_s: float = 2.0) -> FgquadConfig:
    """The cell's resolved config: its scenario, the sweep defaults, its overrides, the duration.

    Raises:
        ConfigError: an unknown key or invalid value in the merged overrides.
    """
    overrides = deep_merge(SWEEP_DEFAULTS, spec.overrides)
    config = load_config(spec.scenario, overrides)
    if spec.auto_duration:
        duration_s = round(walking_duration_s(config, tail_s), 3)
        config = load_config(spec.scenario, deep_merge(overrides, {"sim": {"duration_s": duration_s}}))
    return config


def failed(name: str, exc: BaseException, wall_s: float = 0.0) -> CellResult:
    """A failed cell: its error in one line (``RobotError: sim: feet out of reach ...``) and the traceback."""
    line = " ".join(str(exc).split()) or repr(exc)
    detail = "".join(traceback.format_exception(type(exc), exc, exc.__traceback__))
    return CellResult(name, "failed", f"{type(exc).__name__}: {line}", detail, wall_s=wall_s)


def run_cell(name: str, config_dict: dict[str, Any], log: str | None, estimators: list[str], keep_log: bool) -> CellResult:
    """Simulate (or read) the cell's log, run the estimators causally, score them against the truth.

    Runs on a worker; never raises: any error is the failed cell's result.

    Args:
        name: the cell's name.
        config_dict: the resolved config (``FgquadConfig.model_dump(mode="json")``).
        log: a real log to score; None: simulate one.
        estimators: registered estimator (or variant) names.
        keep_log: return the simulated log too (``log.mcap``).
    """
    t0 = time.perf_counter()
    try:
        with tempfile.TemporaryDirectory(prefix=f"fgquad-sweep-{name}-") as tmp:
            out = Path(tmp)
            metrics, sim = _simulate_run_score(FgquadConfig.model_validate(config_dict), log, estimators, out)
            files = {p.name: p.read_bytes() for p in sorted(out.iterdir())
                     if p.is_file() and (keep_log or p.name != "log.mcap")}
        return CellResult(name, "ok", metrics=metrics, sim=sim, wall_s=time.perf_counter() - t0, files=files)
    except Exception as exc:  # noqa: BLE001 - a cell's failure is its result, whatever it is
        return failed(name, exc, time.perf_counter() - t0)


def _simulate_run_score(config: FgquadConfig, log: str | None, names: list[str], out: Path) -> tuple[dict[str, Any], dict[str, Any]]:
    from fgquad import pipeline
    from fgquad.config import write_resolved
    from fgquad.errors import EvalError

    write_resolved(config, out)
    sim: dict[str, Any] = {}
    if log is None:
        from fgquad.sim import simulate

        t0 = time.perf_counter()
        summary = simulate(config, out / "log.mcap")
        sim = {"duration_s": summary.duration_s, "path_length_m": summary.path_length_m,
               "speed_mps": config.sim.path.speed_mps, "sim_wall_s": time.perf_counter() - t0}
        log = str(out / "log.mcap")
    output = pipeline.run(log, config, names, require_ground_truth=True)
    reference = output.truth.trajectory()
    if reference is None:
        raise EvalError(f"{Path(log).name}: no ground truth to score against")
    estimates = {n: r.trajectory() for n, r in output.results.items()}
    timings = {n: r.timing() for n, r in output.results.items()}
    metrics = pipeline.score(reference, estimates, timings, config, out, log)
    return metrics, sim
