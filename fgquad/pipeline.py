"""The user-level jobs: run estimators over a log, score them, write every output.

``compare()`` reads like its table of contents; the stages are private functions below.
The CLI only parses arguments and calls these.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fgquad.config import FgquadConfig, write_resolved
from fgquad.errors import EstimatorError, EvalError
from fgquad.estimators.runner import (
    GroundTruth,
    RunResult,
    run_estimators,
    startup_heap_frozen,
)
from fgquad.trajectory import Trajectory

log = logging.getLogger(__name__)

Progress = Callable[[float], None]


@dataclass
class RunOutput:
    log_path: Path
    results: dict[str, RunResult]
    truth: GroundTruth
    reader_stats: dict[str, Any]
    log_duration_s: float


def estimator_names(requested: str | None, online_only: bool = False, config: FgquadConfig | None = None) -> list[str]:
    """Parse ``--estimators a,b``; None means every registered estimator in the registry's
    report order (``online_only``: all but the offline ones), then the config's variants."""
    from fgquad.estimators.base import load_all

    registry = load_all()
    variants = config.variants if config is not None else {}
    if not requested:
        names = [n for n, info in registry.items() if info.online or not online_only]
        return names + [n for n, v in variants.items() if v.base in registry and (registry[v.base].online or not online_only)]
    names = [n.strip() for n in requested.split(",") if n.strip()]
    unknown = [n for n in names if n not in registry and n not in variants]
    if unknown:
        raise EstimatorError(f"unknown estimator '{unknown[0]}' (registered: {', '.join([*registry, *variants])})")
    return names


@contextmanager
def null_progress(total_s: float, label: str) -> Iterator[Progress]:
    """A progress factory that shows nothing (``run``, ``build_map`` without a bar)."""
    yield lambda _t: None


def run(
    log_path: str | Path,
    config: FgquadConfig,
    names: list[str],
    progress: Callable[[float, str], Any] | None = None,
    require_ground_truth: bool = False,
    stream_to: Path | None = None,
) -> RunOutput:
    """Stream a log through the named estimators exactly as on the robot.

    Args:
        log_path: MCAP log in the DESIGN schema.
        config: resolved configuration.
        names: registered estimator names.
        progress: context-manager factory ``(total_s, label) -> callback(stamp_s)``.
        require_ground_truth: fail early if the log has no ground-truth pose.
        stream_to: write every output (``<name>.tum``, ``estimates.mcap``,
            ``ground_truth.tum``) into this folder as it is produced and keep none in
            memory (flat memory on long logs); else outputs are kept in the results.
    """
    from fgquad.estimators.base import make_estimators
    from fgquad.io.reader import LogReader
    from fgquad.robot import load_robot

    robot = load_robot(config.robot)
    required = ("imu", "joint_states") + (("ground_truth_pose",) if require_ground_truth else ())
    reader = LogReader(log_path, config.topics, robot.foot_names, required=required)
    config = for_log(config, reader)
    names = _runnable(names, config, reader)
    estimators, context = make_estimators(names, config, robot)  # one front end and one ekf for all of them
    summary = reader.summary
    start = summary.start_s
    bar = progress or null_progress
    sink = None if stream_to is None else _StreamingOutputs(stream_to)
    try:
        with bar(summary.duration_s, f"running {', '.join(names)}") as tick, startup_heap_frozen():
            results, truth = run_estimators(reader, estimators, on_measurement=lambda t: tick(t - start), sink=sink,
                                            front_ends=context.front_ends())
    finally:
        if sink is not None:
            sink.close()
        context.close()
    results = {**{n: results[n] for n in names if n in results}, **results}  # the requested order first
    return RunOutput(Path(log_path), results, truth, reader.stats.as_dict(), summary.duration_s)


def for_log(config: FgquadConfig, reader: Any) -> FgquadConfig:
    """``config`` with the LiDAR off when the log has no ``/points`` and the camera off when it has no
    images: every estimator then runs exactly as without them (no LiDAR stage, worker process or tag
    stage on every message for sensors the log does not have)."""
    if config.lidar.enabled and not reader.has("points"):
        config = config.model_copy(update={"lidar": config.lidar.model_copy(update={"enabled": False})})
    if config.camera.enabled and not reader.has("image"):
        config = config.model_copy(update={"camera": config.camera.model_copy(update={"enabled": False})})
    return config


def _runnable(names: list[str], config: FgquadConfig, reader: Any) -> list[str]:
    """``names`` less the estimators whose streams the log lacks (``kiss_icp`` without ``/points``), said once."""
    from fgquad.estimators.base import load_all

    registry = load_all()
    out = []
    for name in names:
        base = config.variants[name].base if name in config.variants else name
        missing = [r for r in registry[base].requires if not reader.has(r)] if base in registry else []
        if missing:
            log.warning("%s not run: the log has no %s", name, ", ".join(missing))
        else:
            out.append(name)
    if not out:
        raise EstimatorError("no requested estimator can run on this log")
    return out


class _StreamingOutputs:
    """The run outputs, written as they come: per estimator TUM, one MCAP of nav_msgs/Odometry, ground truth TUM."""

    def __init__(self, out_dir: Path) -> None:
        from fgquad.io.writer import LogWriter

        out_dir.mkdir(parents=True, exist_ok=True)
        self.out_dir = out_dir
        self.mcap = LogWriter(out_dir / "estimates.mcap")
        self.mcap.__enter__()
        self.tum: dict[str, Any] = {}
        self.files: dict[str, Path] = {}

    def _tum(self, name: str) -> Any:
        from fgquad.io.tum import TumStreamWriter

        if name not in self.tum:
            self.tum[name] = TumStreamWriter(self.out_dir / f"{name}.tum")
            self.files[name] = self.tum[name].path
        return self.tum[name]

    def write(self, name: str, e: Any) -> None:
        self._tum(name).write(e.stamp_s, e.world_p_base, e.world_q_base_xyzw)
        self.mcap.write_odometry(
            f"/fgquad/{name}/odometry", e.stamp_s, e.world_p_base, e.world_q_base_xyzw, e.world_v_base,
            pose_covariance=e.pose_covariance, twist_covariance=_twist_cov(e.velocity_covariance),
        )

    def write_truth(self, m: Any) -> None:
        from fgquad.measurements import GroundTruthPose

        if isinstance(m, GroundTruthPose):
            self._tum("ground_truth").write(m.stamp_s, m.world_p_body, m.world_q_body_xyzw)

    def close(self) -> None:
        for w in self.tum.values():
            w.close()
        self.mcap.__exit__(None, None, None)


def write_summary(out: RunOutput, out_dir: Path, config: FgquadConfig) -> Path:
    """``summary.json`` (reader statistics, per-estimator timing and counters) and the resolved config."""
    from fgquad.eval.report import json_default

    out_dir.mkdir(parents=True, exist_ok=True)
    write_resolved(config, out_dir)
    summary = {
        "log": str(out.log_path),
        "duration_s": out.log_duration_s,
        "reader": out.reader_stats,
        "estimators": {
            name: {"outputs": res.n_outputs, **res.timing(), "summary": res.summary} for name, res in out.results.items()
        },
    }
    path = out_dir / "summary.json"
    path.write_text(json.dumps(summary, indent=2, default=json_default))
    return path


def write_run_outputs(out: RunOutput, out_dir: Path, config: FgquadConfig) -> dict[str, Path]:
    """Per estimator ``<name>.tum``, one ``estimates.mcap`` (nav_msgs/Odometry per estimator), ``summary.json``."""
    from fgquad.io.tum import write_tum
    from fgquad.io.writer import LogWriter

    out_dir.mkdir(parents=True, exist_ok=True)
    write_resolved(config, out_dir)
    files: dict[str, Path] = {}
    with LogWriter(out_dir / "estimates.mcap") as writer:
        for name, res in out.results.items():
            for e in res.estimates:
                writer.write_odometry(
                    f"/fgquad/{name}/odometry", e.stamp_s, e.world_p_base, e.world_q_base_xyzw, e.world_v_base,
                    pose_covariance=e.pose_covariance,
                    twist_covariance=_twist_cov(e.velocity_covariance),
                )
            if res.estimates:
                files[name] = out_dir / f"{name}.tum"
                write_tum(files[name], res.trajectory())
    gt = out.truth.trajectory()
    if gt is not None:
        files["ground_truth"] = out_dir / "ground_truth.tum"
        write_tum(files["ground_truth"], gt)
    write_summary(out, out_dir, config)
    return files


def _twist_cov(velocity_covariance: Any) -> Any:
    import numpy as np

    if velocity_covariance is None:
        return None
    cov = np.zeros((6, 6))
    cov[:3, :3] = velocity_covariance
    return cov


def score(
    reference: Trajectory,
    estimates: dict[str, Trajectory],
    timings: dict[str, dict[str, float]],
    config: FgquadConfig,
    out_dir: Path,
    log_name: str,
    extra_sections: dict[str, str] | None = None,
) -> dict[str, Any]:
    """Metrics, plots and report for trajectories against a reference; writes metrics.json.

    An estimate that cannot be scored is named under ``metrics["failed"]`` and in the
    report, and left out of the plots; only when none can be scored is it an ``EvalError``.
    """
    from fgquad.eval.metrics import evaluate, write_metrics
    from fgquad.eval.report import write_report

    metrics = evaluate(reference, estimates, timings, config.eval, log_name)
    write_metrics(out_dir, metrics)
    plots: list[Path] = []
    if config.eval.plots:
        from fgquad.eval.plots import plot_all

        scored = {n: estimates[n] for n in metrics["estimators"]}
        plots = plot_all(reference, scored, metrics, out_dir, config.eval.max_time_diff_s)
    write_report(out_dir, metrics, plots, extra_sections)
    return metrics


def compare(
    log_path: str | Path,
    config: FgquadConfig,
    names: list[str],
    out_dir: str | Path,
    progress: Callable[[float, str], Any] | None = None,
) -> dict[str, Any]:
    """Run the estimators on one log and score them against its ground truth."""
    from fgquad.eval.report import run_sections

    out_dir = Path(out_dir)
    output = run(log_path, config, names, progress, require_ground_truth=True)
    write_run_outputs(output, out_dir, config)
    reference = output.truth.trajectory()
    if reference is None:
        raise EvalError(f"{Path(log_path).name}: no ground truth to score against")
    estimates = {n: r.trajectory() for n, r in output.results.items()}
    timings = {n: r.timing() for n, r in output.results.items()}
    sections = run_sections(output.reader_stats, output.results)
    return score(reference, estimates, timings, config, out_dir, str(log_path), sections)
