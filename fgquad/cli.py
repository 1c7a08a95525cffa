"""fgquad command line: parse, call the library, print. Heavy imports live inside commands."""

from __future__ import annotations

import argparse
import json
import logging
import os
import re
import signal
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from fgquad.errors import FgquadError, OutputError

log = logging.getLogger("fgquad")


# ----------------------------------------------------------------------------- helpers


def _console() -> Any:
    from rich.console import Console

    return Console(stderr=True)


@contextmanager
def _progress(total_s: float, label: str) -> Iterator[Any]:
    """A rich progress bar over log time; yields a callback taking elapsed log time [s]."""
    from rich.progress import (
        BarColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    columns = (TextColumn("{task.description}"), BarColumn(), TextColumn("{task.completed:.1f}/{task.total:.1f} s"),
               TimeElapsedColumn(), TimeRemainingColumn())
    with Progress(*columns, console=_console(), transient=True) as bar:
        task = bar.add_task(label, total=max(total_s, 1e-9))
        state = {"n": 0}

        def tick(elapsed_s: float) -> None:
            state["n"] += 1
            if state["n"] % 2000 == 0:
                bar.update(task, completed=min(elapsed_s, total_s))

        yield tick
        bar.update(task, completed=total_s)


def _writable_dir(out: str | Path) -> Path:
    """Create the output folder and prove it writable (a probe file written and deleted), before any work.

    Raises:
        OutputError: a file in the way, or a folder that cannot be created or written.
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise OutputError(f"--out {out}: a file is in the way (the output must be a folder)")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"--out {out}: cannot create the output folder ({exc.strerror or exc})") from None
    probe = out / f".fgquad-probe-{os.getpid()}"
    try:
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise OutputError(f"--out {out}: the output folder is not writable ({exc.strerror or exc})") from None
    return out


def _writable_file(path: str | Path) -> Path:
    """Check that an output file can be written (its folder is created and probed; it is not a folder)."""
    path = Path(path)
    if path.is_dir():
        raise OutputError(f"--out {path}: is a folder (the output must be a file)")
    _writable_dir(path.parent)
    return path


@contextmanager
def _stop_on_signals() -> Iterator[dict[str, int]]:
    """A first SIGTERM or SIGINT ends the log stream there, as if the log ended (every output is
    then written as usual); a second one interrupts at once. Yields ``{"signal": number}`` once one came."""
    from fgquad.io.reader import clear_stop, request_stop

    got: dict[str, int] = {}

    def handler(signum: int, frame: Any) -> None:
        if got:
            raise KeyboardInterrupt
        got["signal"] = signum
        request_stop()

    previous = {sig: signal.signal(sig, handler) for sig in (signal.SIGTERM, signal.SIGINT)}
    try:
        yield got
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)
        clear_stop()


def _stopped(got: dict[str, int], out: Path) -> int:
    """The exit status after a run: 128 + the signal that stopped it early, else 0."""
    if not got:
        return 0
    name = signal.Signals(got["signal"]).name
    print(f"fgquad: stopped by {name}; the outputs up to then are in {out}", file=sys.stderr)
    return 128 + got["signal"]


def _load_config(path: str | None, map_path: str | None = None) -> Any:
    """The config; ``--map`` sets ``lidar.map`` (checked now: one line, before any work, if it is no file)."""
    from fgquad.config import load_config

    config = load_config(path, {"lidar": {"map": map_path}} if map_path else None)
    if config.lidar.map is not None:  # a missing, empty or unreadable map: one line now, whatever the log holds
        from fgquad.errors import LidarError
        from fgquad.lidar.registration import load_points

        if not Path(config.lidar.map).is_file():
            raise LidarError(f"map {config.lidar.map}: no such file")
        load_points(config.lidar.map)
    return config


def _print_metrics(metrics: dict[str, Any]) -> None:
    from rich.console import Console

    from fgquad.eval.report import metrics_table

    console, table = Console(), metrics_table(metrics)
    if not console.is_terminal:  # piped or captured: no width to fit, so no truncated estimator names
        console = Console(width=console.measure(table, options=console.options.update_width(1000)).maximum)
    console.print(table)


# ----------------------------------------------------------------------------- commands


def cmd_info(args: argparse.Namespace) -> int:
    from fgquad.io.reader import read_summary

    out = _writable_dir(args.out) if args.out else None
    summary = read_summary(args.log, exact_times=True)
    rows = [
        {"topic": t.topic, "type": t.ros_type, "count": t.count, "rate_hz": round(t.rate_hz, 2)}
        for t in sorted(summary.topics.values(), key=lambda t: t.topic)
    ]
    print(f"{summary.path}")
    print(f"duration: {summary.duration_s:.3f} s   messages: {summary.message_count}")
    width = max(len(r["topic"]) for r in rows) if rows else 5
    twidth = max(len(r["type"]) for r in rows) if rows else 4
    print(f"{'topic':<{width}}  {'type':<{twidth}}  {'count':>8}  {'rate [Hz]':>9}")
    for r in rows:
        print(f"{r['topic']:<{width}}  {r['type']:<{twidth}}  {r['count']:>8}  {r['rate_hz']:>9.2f}")
    if out is not None:
        from fgquad.config import write_resolved

        write_resolved(_load_config(args.config), out)
        (out / "info.json").write_text(json.dumps({"log": summary.path, "duration_s": summary.duration_s, "topics": rows}, indent=2))
    return 0


def cmd_simulate(args: argparse.Namespace) -> int:
    from fgquad.config import load_config, write_resolved
    from fgquad.sim import simulate

    out = _writable_file(args.out)
    config = load_config(args.scenario or args.config)
    t0 = time.perf_counter()
    result = simulate(config, out, seed=args.seed)
    write_resolved(config, out.parent)
    print(f"wrote {out} ({result.duration_s:.1f} s of log, path {result.path_length_m:.2f} m) in {time.perf_counter() - t0:.1f} s")
    return 0


def cmd_run(args: argparse.Namespace) -> int:
    from fgquad import pipeline

    out = _writable_dir(args.out)
    config = _load_config(args.config, args.map)
    names = pipeline.estimator_names(args.estimators, online_only=True, config=config)
    if args.realtime:
        return _realtime_and_report(args.log, config, names, out, args.speed)
    return _run_and_report(args.log, config, names, out, args.verbose)


def _realtime_and_report(log: str, config: Any, names: list[str], out: Path, speed: float) -> int:
    """``run --realtime``: each estimator alone, paced to the wall clock; a latency table and ``realtime.json``."""
    from fgquad.config import write_resolved
    from fgquad.online import replay_realtime

    write_resolved(config, out)
    print(f"replaying {Path(log).name} at {speed:g}x real time, each of {', '.join(names)} alone in turn ...")
    reports = replay_realtime(log, config, names, speed)  # paced in memory: a signal interrupts it (exit 130)
    head = ["estimator", "IMU samples", "outputs", "latency p50 [ms]", "p99 [ms]", "max [ms]", "late outputs", "fallbacks"]
    rows = [[n, str(r.imu_samples), str(r.imu_outputs), f"{r.latency_ms_p50:.3f}", f"{r.latency_ms_p99:.3f}",
             f"{r.latency_ms_max:.3f}", str(r.late_outputs), str(len(r.fallbacks))] for n, r in reports.items()]
    widths = [max(len(r[i]) for r in [head, *rows]) for i in range(len(head))]
    for r in [head, *rows]:
        print("  ".join([r[0].ljust(widths[0])] + [c.rjust(w) for c, w in zip(r[1:], widths[1:])]).rstrip())
    print("latency: from an IMU sample's arrival (its time in the log on the wall clock) to its output; "
          "late: the output came after the next IMU sample was due")
    path = out / "realtime.json"
    path.write_text(json.dumps({"log": str(log), "speed": speed, "estimators": {n: r.as_dict() for n, r in reports.items()}}, indent=2))
    print(f"wrote {path}")
    return 0


def cmd_batch(args: argparse.Namespace) -> int:
    out = _writable_dir(args.out)
    config = _load_config(args.config)
    return _run_and_report(args.log, config, ["batch"], out, args.verbose)


def _run_and_report(log: str, config: Any, names: list[str], out: Path, verbose: bool) -> int:
    from fgquad import pipeline
    from fgquad.config import write_resolved

    write_resolved(config, out)  # first: a run killed outright still leaves its config
    with _stop_on_signals() as got:
        output = pipeline.run(log, config, names, _progress, stream_to=out)
        pipeline.write_summary(output, out, config)
        _print_run(output, verbose)
        print(f"wrote {', '.join(str(out / f'{n}.tum') for n in output.results)}, {out / 'estimates.mcap'} and {out / 'summary.json'}")
    return _stopped(got, out)


# the summary counters the run table adds up as warnings: inputs rejected or dropped, errors, restarts, IMU gaps
_WARNING_COUNTERS = re.compile(r"^(rejected|dropped|unknown)_|_(rejected|errors)$|^(restarts|imu_gaps)$")


def _warning_count(summary: dict[str, Any]) -> int:
    n = 0
    for key, value in summary.items():
        if key == "ekf":  # a shared front end: counted in its own row
            continue
        if isinstance(value, dict):
            n += _warning_count(value)
        elif isinstance(value, int) and not isinstance(value, bool) and _WARNING_COUNTERS.search(key):
            n += value
    return n


def _run_rows(output: Any) -> list[list[str]]:
    rows = []
    for name, res in output.results.items():
        t, s = res.timing(), res.summary
        if "shared_with" in s or "derived_from" in s:
            where = f"in {s['shared_with']}" if "shared_with" in s else f"from {s['derived_from']}"
            speed = [where, "", ""]
        else:
            speed = [f"{t['update_ms_p50']:.3f}", f"{t['update_ms_p99']:.3f}", f"{t['realtime_factor']:.1f}"]
        fallbacks = s.get("fallbacks")
        rows.append([name, str(res.n_outputs), f"{t['output_rate_hz']:.0f}", *speed,
                     str(fallbacks) if isinstance(fallbacks, int) else "-", str(_warning_count(s))])
    return rows


def _reader_line(stats: dict[str, Any]) -> str:
    parts = [f"{stats.get('messages', 0)} messages"]
    for key, value in stats.items():
        if key == "messages" or not value:
            continue
        if key == "stopped_at_s":
            parts.append(f"stopped early at {value:.3f} s")
        elif isinstance(value, dict):
            parts.append(f"{key} {sum(value.values())} ({', '.join(f'{k} {v}' for k, v in value.items())})")
        else:
            parts.append(f"{key} {value}")
    return "reader: " + ", ".join(parts)


def _print_run(output: Any, verbose: bool) -> None:
    """One row per estimator (its counters are in summary.json; ``-v`` prints them too), the reader's drops."""
    head = ["estimator", "outputs", "rate [Hz]", "update p50 [ms]", "p99 [ms]", "real time [x]", "fallbacks", "warnings"]
    rows = _run_rows(output)
    widths = [max(len(r[i]) for r in [head, *rows]) for i in range(len(head))]
    for r in [head, *rows]:
        print("  ".join([r[0].ljust(widths[0])] + [c.rjust(w) for c, w in zip(r[1:], widths[1:])]).rstrip())
    print("warnings: the rejected or dropped inputs, errors, restarts and IMU gaps in each estimator's counters (summary.json)")
    # each shared front end's time once, though it is in the time of every estimator that reads it
    shared = {r.summary["front_end"]: r.summary["front_end_time_s"] for r in output.results.values() if "front_end" in r.summary}
    total = sum(r.total_time_s - r.summary.get("front_end_time_s", 0.0) for r in output.results.values()) + sum(shared.values())
    if total > 0:
        print(f"all together: {output.log_duration_s / total:.1f}x real time ({total:.1f} s for {output.log_duration_s:.1f} s of log)")
    print(_reader_line(output.reader_stats))
    if verbose:
        for name, res in output.results.items():
            print(f"{name}: {json.dumps(res.summary, default=str)}")
        print(f"reader: {json.dumps(output.reader_stats)}")


def cmd_compare(args: argparse.Namespace) -> int:
    from fgquad import pipeline

    out = _writable_dir(args.out)
    config = _load_config(args.config, getattr(args, "map", None))
    names = pipeline.estimator_names(args.estimators, config=config)
    with _stop_on_signals() as got:
        metrics = pipeline.compare(args.log, config, names, out, _progress)
        _print_metrics(metrics)
        print(f"wrote {out / 'metrics.json'} and {out / 'report.md'}")
    return _stopped(got, out)


def cmd_evaluate(args: argparse.Namespace) -> int:
    from fgquad import pipeline
    from fgquad.config import write_resolved
    from fgquad.io.tum import read_tum

    out = _writable_dir(args.out)
    config = _load_config(args.config)
    write_resolved(config, out)
    reference = read_tum(args.reference)
    estimates = {Path(p).stem: read_tum(p) for p in args.estimates}
    metrics = pipeline.score(reference, estimates, {}, config, out, str(args.reference))
    _print_metrics(metrics)
    print(f"wrote {out / 'metrics.json'} and {out / 'report.md'}")
    return 0


def cmd_map(args: argparse.Namespace) -> int:
    from fgquad.lidar.mapping import build_map

    out = _writable_file(args.out)
    config = _load_config(args.config)
    with _stop_on_signals() as got:
        summary = build_map(args.log, config, out, voxel_m=args.voxel, max_range_m=args.max_range, progress=_progress)
    lo, hi = summary.extent_min, summary.extent_max
    print(f"wrote {summary.path}: {summary.n_points} points, extent x [{lo[0]:.2f}, {hi[0]:.2f}] y [{lo[1]:.2f}, {hi[1]:.2f}] "
          f"z [{lo[2]:.2f}, {hi[2]:.2f}] m; {summary.n_registered} of {summary.n_scans} scans "
          f"({summary.n_anchored} anchored to the map before them) at {summary.scans_per_s:.1f} scans/s")
    return 130 if got else 0


def cmd_register(args: argparse.Namespace) -> int:
    from fgquad.lidar.register_cli import register_command

    return register_command(args)


def cmd_tags(args: argparse.Namespace) -> int:
    from fgquad.camera.tags_cli import tags_command

    return tags_command(args)


def cmd_calibrate(args: argparse.Namespace) -> int:
    from fgquad.camera.calibrate_cli import calibrate_command

    return calibrate_command(args)


def cmd_demo(args: argparse.Namespace) -> int:
    from fgquad import pipeline
    from fgquad.config import simulated_robot
    from fgquad.sim import simulate

    t0 = time.perf_counter()
    out = _writable_dir(args.out)
    config = _load_config(args.config)
    config = simulated_robot(config)  # the simulator's robot is its URDF: no calibration error to carry
    log_path = out / "demo.mcap"
    _console().print(f"simulating the default scenario into {log_path} ...")
    simulate(config, log_path)
    names = pipeline.estimator_names(args.estimators, config=config)
    metrics = pipeline.compare(log_path, config, names, out, _progress)
    _print_metrics(metrics)
    print(f"wrote {out / 'report.md'}; demo took {time.perf_counter() - t0:.1f} s")
    return 0


def cmd_sweep(args: argparse.Namespace) -> int:
    from fgquad.sweep import run_sweep

    out = _writable_dir(args.out)
    names = [n.strip() for n in args.estimators.split(",") if n.strip()] if args.estimators else None
    with _sweep_progress() as on_result:
        result = run_sweep(args.grid, out, names, address=args.address, workers=args.workers,
                           keep_logs=True if args.keep_logs else None, on_result=on_result)
    _print_sweep(result, out)
    if result.interrupted:
        print("fgquad: sweep interrupted; the cells done by then are in the table, the others marked not run", file=sys.stderr)
        return 130
    return 1 if result.failed else 0  # every output is written all the same


@contextmanager
def _sweep_progress() -> Iterator[Any]:
    """A rich bar over the cells; each failed cell is printed above it as it comes."""
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    console = _console()
    columns = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
               TimeRemainingColumn())
    with Progress(*columns, console=console, transient=True) as bar:
        task = bar.add_task("sweep", total=None)
        state = {"failed": 0}

        def on_result(res: Any, done: int, total: int) -> None:
            if res.status != "ok":
                state["failed"] += 1
                bar.console.print(f"[red]failed[/red] {res.name}: {res.error}", highlight=False)
            bar.update(task, total=total, completed=done,
                       description=f"sweep: {res.name} ({res.wall_s:.0f} s)" + (f", {state['failed']} failed" if state["failed"] else ""))

        yield on_result


def _print_sweep(result: Any, out: Path) -> None:
    """Per estimator the mean ATE and end yaw over the simulated cells that scored it, and in how many
    the graph's ATE is at most the ekf's; each real log's row; the failed cells."""
    import statistics

    ok = [r for r in result.table if r["status"] == "ok" and r["ate_rmse_m"] is not None]
    simulated = [r for r in ok if r["speed_mps"] is not None]
    print(f"{len(result.results)} cells, {len(result.failed)} failed, in {result.wall_s:.0f} s")
    for name in dict.fromkeys(r["estimator"] for r in simulated):
        mine = [r for r in simulated if r["estimator"] == name]
        ate = statistics.mean(r["ate_rmse_m"] for r in mine)
        yaw = statistics.mean(abs(r["end_yaw_deg"]) for r in mine)
        print(f"  {name:<16} mean ATE {100 * ate:6.2f} cm   mean end yaw {yaw:5.2f} deg   ({len(mine)} simulated cells)")
    graph = [r for r in simulated if r["estimator"] == "graph" and r["le_ekf"] is not None]
    if graph:
        print(f"  graph <= ekf in {sum(r['le_ekf'] for r in graph)} of {len(graph)} simulated cells")
    for cell in dict.fromkeys(r["cell"] for r in ok if r["speed_mps"] is None):
        scores = ", ".join(f"{r['estimator']} {100 * r['ate_rmse_m']:.2f} cm / {abs(r['end_yaw_deg']):.2f} deg"
                           for r in ok if r["cell"] == cell)
        print(f"  {cell} (real log), ATE / end yaw: {scores}")
    for res in result.failed:
        print(f"failed: {res.name}: {res.error}")
    print(f"wrote {out / 'summary.csv'}, {out / 'summary.md'}, the heatmaps and {out / 'cells'}/<cell>/metrics.json")


# ----------------------------------------------------------------------------- parser


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="fgquad", description="State estimation for legged robots: EKF and factor-graph smoothing.")
    parser.add_argument("-v", "--verbose", action="store_true", help="log debug messages")
    sub = parser.add_subparsers(dest="command", required=True)

    def common(p: argparse.ArgumentParser, out_default: str | None, estimators: bool, out_help: str = "output directory") -> None:
        p.add_argument("--config", help="YAML config (defaults in code; the file overrides them)")
        p.add_argument("--out", default=out_default, required=out_help.startswith("output log"), help=out_help)
        if estimators:
            p.add_argument("--estimators", help="comma-separated estimator names (default: all registered)")

    p = sub.add_parser("info", help="topics, types, counts, rates and duration of a log")
    p.add_argument("log")
    common(p, None, False)
    p.set_defaults(func=cmd_info)

    p = sub.add_parser("simulate", help="write a synthetic log with ground truth")
    p.add_argument("scenario", nargs="?", help="scenario YAML (default: the built-in default scenario)")
    common(p, None, False, out_help="output log (.mcap); the resolved config goes next to it")
    p.add_argument("--seed", type=int, default=None, help="random seed (default: the scenario's)")
    p.set_defaults(func=cmd_simulate)

    map_help = "prior LiDAR map (PLY/PCD, from fgquad map) to localise in; without it, LiDAR odometry only"
    p = sub.add_parser("run", help="stream a log through the online estimators")
    p.add_argument("log")
    common(p, "out/run", True)
    p.add_argument("--map", help=map_help)
    p.add_argument("--realtime", action="store_true",
                   help="replay paced to the wall clock, each estimator alone, and report IMU-to-output latency and late outputs")
    p.add_argument("--speed", type=float, default=1.0, help="with --realtime: replay speed factor (default 1: real time)")
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("batch", help="re-optimise a whole log offline (full-batch Levenberg-Marquardt over the graph's factors)")
    p.add_argument("log")
    common(p, "out/batch", False)
    p.set_defaults(func=cmd_batch)

    p = sub.add_parser("compare", help="run estimators on a log and score them against its ground truth")
    p.add_argument("log")
    common(p, "out/compare", True)
    p.add_argument("--map", help=map_help)
    p.set_defaults(func=cmd_compare)

    p = sub.add_parser("evaluate", help="score TUM trajectories against a reference TUM file")
    p.add_argument("reference")
    p.add_argument("estimates", nargs="+")
    common(p, "out/evaluate", False)
    p.set_defaults(func=cmd_evaluate)

    p = sub.add_parser("map", help="build a prior LiDAR map (KISS-ICP odometry in the graph) from a log's /points")
    p.add_argument("log")
    common(p, None, False, out_help="output log (.ply or .pcd map)")
    p.add_argument("--voxel", type=float, default=0.05, help="the map's voxel size [m] (default 0.05)")
    p.add_argument("--max-range", type=float, default=30.0, help="points further from the sensor are left out [m] (default 30)")
    p.set_defaults(func=cmd_map)

    p = sub.add_parser("register", help="register two point clouds (PCD/PLY) and print target_T_source")
    p.add_argument("source")
    p.add_argument("target")
    p.add_argument("--init", help="initial target_T_source: a text file with a 4x4 matrix (default identity)")
    p.add_argument("--method", choices=["ndt", "gicp"], default="ndt")
    p.add_argument("--voxel", type=float, default=0.2, help="source downsampling voxel [m] (default 0.2)")
    p.add_argument("--out", help="output directory for registration.json")
    p.set_defaults(func=cmd_register)

    p = sub.add_parser("tags", help="detect AprilTag/ArUco markers in images and print each camera_T_tag with its covariance")
    p.add_argument("images", nargs="+", metavar="IMAGE")
    p.add_argument("--camera", required=True, help="calibration: a ROS camera_info YAML (camera_calibration's output)")
    p.add_argument("--tag-size", type=float, required=True, help="edge of the tag's black square [m]")
    p.add_argument("--family", default="tag36h11", help="AprilTag family (tag36h11, ...) or OpenCV dictionary (DICT_4X4_50, ...)")
    p.add_argument("--sigma-px", type=float, default=1.0, help="corner noise per axis for the covariance [px] (default 1)")
    p.add_argument("--json", action="store_true", help="print one JSON document instead of text")
    p.set_defaults(func=cmd_tags)

    p = sub.add_parser("calibrate", help="camera-to-base extrinsic base_T_camera: from a laser tracker session or hand-eye from a mocap log")
    modes = p.add_subparsers(dest="mode", required=True)
    q = modes.add_parser("tracker", help="from a tracker session YAML (docs/calibration.md)")
    q.add_argument("session", metavar="SESSION.yaml")
    q.add_argument("--out", help="output directory for camera.yaml and report.json")
    q = modes.add_parser("handeye", help="from a log with images of a static tag and the ground-truth base pose")
    q.add_argument("log", metavar="LOG.mcap")
    q.add_argument("--config", help="YAML config (topics, robot.camera's intrinsics, sim.tags' sizes)")
    q.add_argument("--tag-id", type=int, action="append", required=True, help="a static tag's id (repeat for several)")
    q.add_argument("--tag-size", type=float, help="edge of the tag's black square [m] (default: the config's sim.tags)")
    q.add_argument("--family", default="tag36h11", help="tag family (default tag36h11)")
    q.add_argument("--sigma-px", type=float, default=1.0, help="corner noise per axis for the tag poses' covariance [px]")
    q.add_argument("--out", help="output directory for camera.yaml and report.json")
    p.set_defaults(func=cmd_calibrate)

    p = sub.add_parser("sweep", help="simulate, run and score a grid of scenarios (and real logs) on Dask; one table and plots")
    p.add_argument("grid", metavar="GRID.yaml", help="the grid (docs/sweep.md)")
    p.add_argument("--out", default="out/sweep", help="output directory (default out/sweep)")
    p.add_argument("--estimators", help="comma-separated estimator names (default: the grid's)")
    p.add_argument("--address", help="a Dask scheduler to run on (tcp://host:8786); default: a local cluster")
    p.add_argument("--workers", type=int, help="local worker processes (default: the cores)")
    p.add_argument("--keep-logs", action="store_true", help="keep each simulated log.mcap in its cell's folder")
    p.set_defaults(func=cmd_sweep)

    p = sub.add_parser("demo", help="simulate the default scenario and compare every estimator on it")
    common(p, "out/demo", True)
    p.set_defaults(func=cmd_demo)
    return parser


def _interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    previous = signal.signal(signal.SIGTERM, _interrupt)  # SIGTERM as SIGINT (run, batch, compare stop gracefully)
    try:
        return int(args.func(args) or 0)
    except FgquadError as exc:
        print(f"fgquad: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("fgquad: interrupted", file=sys.stderr)
        return 130
    finally:
        signal.signal(signal.SIGTERM, previous)


if __name__ == "__main__":
    sys.exit(main())
