"""Processing speed of the online estimators on the real Go1 log.

    python benchmarks/estimator_speed.py [LOG.mcap] [--config FILE] [--repeat N] [--estimators a,b] [--no-cli]

The log is read once into memory (``LogReader``, ground truth dropped); then, in the same
process, every estimator is built afresh, with the config ``fgquad run`` makes for the log
(``pipeline.for_log``: no LiDAR stage on a log without ``/points``), and fed the whole stream
``--repeat`` times, and the best pass counts. Per estimator it prints the time per IMU sample [µs] (the joint,
foot-sensor and plan messages between two IMU samples included), the real-time factor
(log duration / processing time, as ``fgquad run`` reports it) and the time relative to
``gtsam_inekf`` (a C++ filter behind a thin Python adapter): on a noisy shared machine the
ratios are what to compare between versions, not the absolute times.

Then the steady state, which a busy machine disturbs less: every estimator is run over the
first 30 % of the stream (the static start, the warm-up), and the rest is cut into slices of
``--slice`` messages, each timed for every estimator in turn; per estimator the median time per
IMU sample over the slices and the median over the slices of its ratio to ``gtsam_inekf`` in
the same slice. Whole passes a few seconds apart can land in different speeds of a shared
machine (the ekf's ratio over whole passes moved between 1.18 and 1.52 for the same code in
one afternoon); slices a few milliseconds apart rarely do (1.35-1.39).

It also prints how long each estimator took to build the first time in the process:
the ekf compiles its numba kernels there (or, once they are in numba's on-disk cache next
to the modules, loads them), so that none of it falls on the first ``process`` calls.

Last, the full command ``fgquad run LOG --config FILE --estimators ekf`` in a subprocess
(best of ``--repeat`` runs): the real-time factor it prints (estimator time only, but with
the log being decoded between the estimator's calls, which costs it cache) and the one of
its wall-clock time (reading the log, loading the robot and writing the outputs included).
"""

from __future__ import annotations

import argparse
import importlib
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from fgquad.datasets import go1_square_log

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_CONFIG = ROOT / "configs" / "go1_square.yaml"
DEFAULT_ESTIMATORS = ("ekf", "kin", "gtsam_inekf", "dead_reckoning")
REFERENCE = "gtsam_inekf"


def load_stream(log_path: Path, config_path: Path) -> tuple[list, float, int]:
    """The log's measurements for the estimators (no ground truth), its duration [s] and IMU sample count.

    The duration is the whole log's (ground truth included), as ``fgquad run`` divides by it.
    """
    from fgquad.measurements import ImuSample

    _, _, reader = config_robot_reader(log_path, config_path)
    stream = list(reader)
    return stream, reader.summary.duration_s, sum(isinstance(m, ImuSample) for m in stream)


def config_robot_reader(log_path: Path, config_path: Path, package: str = "fgquad") -> tuple:
    """The config as ``fgquad run`` makes it for the log (no LiDAR stage without ``/points``: ``pipeline.for_log``),
    the robot model and the log's reader, with every estimator module imported (their imports are not the build).

    ``package``: the fgquad package to do it with (``benchmarks/speed_ab.py`` passes another revision's copy).
    """
    def mod(name: str) -> Any:
        return importlib.import_module(f"{package}.{name}")

    config = mod("config").load_config(config_path)
    robot = mod("robot").load_robot(config.robot)
    reader = mod("io.reader").LogReader(log_path, config.topics, robot.foot_names, required=("imu", "joint_states"),
                                        ground_truth=False)
    mod("estimators.base").load_all()
    return mod("pipeline").for_log(config, reader), robot, reader


def run_config(log_path: Path, config_path: Path) -> tuple:
    """The config for the log and the robot model (:func:`config_robot_reader`)."""
    config, robot, _ = config_robot_reader(log_path, config_path)
    return config, robot


def time_estimators(names: list[str], stream: list, config: Any, robot: Any, repeat: int) -> tuple[dict[str, float], dict[str, float]]:
    """Best processing time [s] per estimator over ``repeat`` passes of the stream, each by a freshly built one,
    and the time [s] its first build took (kernel compilation or cache loading included).

    The passes alternate between the estimators, so that a slow spell of the machine does
    not fall on one of them only.
    """
    from fgquad.estimators.base import make_estimator

    best = dict.fromkeys(names, float("inf"))
    first_build: dict[str, float] = {}
    clock = time.perf_counter
    for _ in range(repeat):
        for name in names:
            t0 = clock()
            process = make_estimator(name, config, robot).process
            first_build.setdefault(name, clock() - t0)
            t0 = clock()
            for m in stream:
                process(m)
            best[name] = min(best[name], clock() - t0)
    return best, first_build


def time_slices(names: list[str], stream: list, config: Any, robot: Any, slice_messages: int,
                warm_fraction: float = 0.3) -> tuple[dict[str, float], dict[str, float], int]:
    """Steady-state time per IMU sample [µs], median over slices of the stream after ``warm_fraction``
    of it, per estimator; the median per-slice ratio to :data:`REFERENCE` (when it runs); the slice count.

    Every estimator is built once and fed the first ``warm_fraction`` of the stream untimed; each
    later slice of ``slice_messages`` messages is then timed for every estimator in turn.
    """
    from statistics import median

    from fgquad.estimators.base import make_estimator
    from fgquad.measurements import ImuSample

    start = int(warm_fraction * len(stream))
    processes = {}
    for name in names:
        process = make_estimator(name, config, robot).process
        for m in stream[:start]:
            process(m)
        processes[name] = process
    per_sample: dict[str, list[float]] = {name: [] for name in names}
    clock = time.perf_counter
    for i in range(start, len(stream) - slice_messages + 1, slice_messages):
        part = stream[i : i + slice_messages]
        n_imu = sum(isinstance(m, ImuSample) for m in part)
        if n_imu == 0:  # a --slice shorter than the messages between two IMU samples
            continue
        for name, process in processes.items():
            t0 = clock()
            for m in part:
                process(m)
            per_sample[name].append((clock() - t0) / n_imu * 1e6)
    n_slices = len(per_sample[names[0]])
    if n_slices == 0:
        return {}, {}, 0
    ref = per_sample.get(REFERENCE)
    ratios = {name: median(a / b for a, b in zip(times, ref)) for name, times in per_sample.items()} if ref else {}
    return {name: median(times) for name, times in per_sample.items()}, ratios, n_slices


def time_cli(log_path: Path, config_path: Path, duration_s: float, repeat: int) -> tuple[float | None, float]:
    """``fgquad run ... --estimators ekf``, best of ``repeat`` runs: its printed real-time factor and its wall-clock one."""
    printed: float | None = None
    wall = 0.0
    for _ in range(repeat):
        with tempfile.TemporaryDirectory() as out:
            cmd = [sys.executable, "-m", "fgquad", "run", str(log_path), "--config", str(config_path), "--estimators", "ekf", "--out", out]
            t0 = time.perf_counter()
            done = subprocess.run(cmd, capture_output=True, text=True, check=True)
            wall = max(wall, duration_s / (time.perf_counter() - t0))
        match = re.search(r"all together: ([0-9.]+)x real time", done.stdout)
        if match:
            printed = max(printed or 0.0, float(match.group(1)))
    return printed, wall


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("log", nargs="?", default=str(go1_square_log()))
    parser.add_argument("--config", default=str(DEFAULT_CONFIG))
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--estimators", default=",".join(DEFAULT_ESTIMATORS))
    parser.add_argument("--slice", type=int, default=1200, help="messages per slice of the steady-state timing")
    parser.add_argument("--no-cli", action="store_true", help="skip the fgquad run subprocess")
    args = parser.parse_args()
    log_path, config_path = Path(args.log), Path(args.config)
    names = [n.strip() for n in args.estimators.split(",") if n.strip()]

    t0 = time.perf_counter()
    stream, duration_s, n_imu = load_stream(log_path, config_path)
    print(f"{log_path.name}: {len(stream)} messages, {n_imu} IMU samples, {duration_s:.1f} s (read in {time.perf_counter() - t0:.1f} s)")
    config, robot = run_config(log_path, config_path)
    times, first_build = time_estimators(names, stream, config, robot, args.repeat)
    ref = times.get(REFERENCE)
    print(f"{'estimator':>15}  {'us/IMU sample':>13}  {'real time':>9}  {'/ ' + REFERENCE:>14}  {'first build':>11}   (best of {args.repeat})")
    for name, t in times.items():
        ratio = f"{t / ref:14.2f}" if ref else f"{'-':>14}"
        print(f"{name:>15}  {t / n_imu * 1e6:13.1f}  {duration_s / t:8.1f}x  {ratio}  {first_build[name]:10.2f}s")
    steady, ratios, n_slices = time_slices(names, stream, config, robot, args.slice)
    if n_slices:
        print(f"steady state, {n_slices} slices of {args.slice} messages after the first 30 % (medians):")
        print(f"{'estimator':>15}  {'us/IMU sample':>13}  {'/ ' + REFERENCE:>14}")
        for name, t in steady.items():
            ratio = f"{ratios[name]:14.2f}" if ratios else f"{'-':>14}"
            print(f"{name:>15}  {t:13.1f}  {ratio}")
    if not args.no_cli:
        printed, wall = time_cli(log_path, config_path, duration_s, args.repeat)
        shown = f"{printed:.1f}x" if printed is not None else "?"
        print(f"fgquad run --estimators ekf (best of {args.repeat}): {shown} real time as printed (estimator time only), "
              f"{wall:.1f}x by wall clock (reading the log and writing the outputs included)")


if __name__ == "__main__":
    main()
