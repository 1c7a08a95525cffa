"""Speed and memory of the factor-graph back end.

    python benchmarks/graph_speed.py [--config configs/go1_square.yaml] [--skip-long] [--out DIR]

1. Smoother update times (p50 / p99 / max, 10 Hz keyframes, 2 s lag: the ``graph``
   defaults) and the real-time factor of ``graph`` + ``ekf`` streamed together, as
   ``fgquad run LOG --estimators graph,ekf`` does (one ekf, shared), on the real Go1 log;
   the ``ekf`` alone, run next in the same process, is the baseline (this 2-core machine
   is noisy: compare the ratio).
2. ``batch`` on a 10-minute simulated log: wall time of the whole job (reading, the ekf
   front end, building the graph, Levenberg–Marquardt, the IMU-rate output).
3. Memory: a 30-minute simulated log through the streaming ``run`` (graph + ekf); the
   resident set size at minutes 1, 5, 10, 20 and 30 of log time, and the growth between
   minute 5 and minute 30, in a fresh process.

``--skip-long`` runs only 1.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from fgquad import pipeline
from fgquad.config import load_config
from fgquad.datasets import go1_square_log
from fgquad.sim import simulate

ROOT = Path(__file__).resolve().parents[1]


def rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * 4096 / 1e6


def real_log(config: Path) -> dict:
    cfg = load_config(config)
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        out = pipeline.run(go1_square_log(), cfg, ["graph", "ekf"], stream_to=Path(d))
        wall = time.perf_counter() - t0
    g, e = out.results["graph"], out.results["ekf"]
    s = g.summary
    both = out.log_duration_s / (g.total_time_s + e.total_time_s)  # the ekf is the graph's own (shared), its time is in g
    with tempfile.TemporaryDirectory() as d:  # the baseline: the ekf alone, same process
        alone = pipeline.run(go1_square_log(), cfg, ["ekf"], stream_to=Path(d)).results["ekf"]
    return {
        "log_s": out.log_duration_s,
        "smoother_updates": s["smoother_updates"],
        "update_ms_p50": s["smoother_update_ms_p50"],
        "update_ms_p99": s["smoother_update_ms_p99"],
        "update_ms_max": s["smoother_update_ms_max"],
        "fallbacks": s["fallbacks"],
        "realtime_graph_plus_ekf": both,
        "realtime_ekf_alone": alone.timing()["realtime_factor"],
        "graph_plus_ekf_time_over_ekf_alone": (g.total_time_s + e.total_time_s) / alone.total_time_s,
        "wall_s": wall,
    }


def sim_log(minutes: float, out: Path) -> Path:
    cfg = load_config(ROOT / "configs" / "scenarios" / "default.yaml",
                      overrides={"sim": {"duration_s": minutes * 60.0, "path": {"laps": minutes * 60.0 * 0.5 / 12.0 * 0.95}}})
    t0 = time.perf_counter()
    simulate(cfg, out)
    print(f"  simulated {minutes:.0f} min in {time.perf_counter() - t0:.0f} s")
    return out


def batch_10min(tmp: Path) -> dict:
    log = sim_log(10.0, tmp / "sim10.mcap")
    cfg = load_config(ROOT / "configs" / "scenarios" / "default.yaml")
    t0 = time.perf_counter()
    out = pipeline.run(log, cfg, ["batch"], stream_to=tmp / "batch10")
    wall = time.perf_counter() - t0
    s = out.results["batch"].summary
    return {"log_s": out.log_duration_s, "wall_s": wall, "keyframes": s["keyframes"], "factors": s["factors"],
            "iterations": s["iterations"], "estimator_s": out.results["batch"].total_time_s}


def memory_30min(tmp: Path) -> dict:
    log = sim_log(30.0, tmp / "sim30.mcap")
    cfg = load_config(ROOT / "configs" / "scenarios" / "default.yaml")
    marks = [60.0, 300.0, 600.0, 1200.0, 1799.0]
    rss: dict[str, float] = {}

    def progress(total_s: float, label: str):
        from contextlib import contextmanager

        @contextmanager
        def bar():
            def tick(t: float) -> None:
                if marks and t >= marks[0]:
                    rss[f"{marks.pop(0) / 60:.0f} min"] = rss_mb()

            yield tick

        return bar()

    t0 = time.perf_counter()
    out = pipeline.run(log, cfg, ["graph", "ekf"], progress, stream_to=tmp / "run30")
    return {"rss_mb": rss, "growth_5_to_30_min_mb": rss.get("30 min", float("nan")) - rss.get("5 min", float("nan")),
            "wall_s": time.perf_counter() - t0, "fallbacks": out.results["graph"].summary["fallbacks"]}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--config", default=str(ROOT / "configs" / "go1_square.yaml"))
    ap.add_argument("--skip-long", action="store_true")
    ap.add_argument("--out", default=None, help="keep the simulated logs here (default: a temporary folder)")
    ap.add_argument("--memory-only", action="store_true", help="only 3., in this process (main runs it so, in a fresh one)")
    args = ap.parse_args()
    if args.memory_only:
        with tempfile.TemporaryDirectory() as d:
            tmp = Path(args.out or d)
            tmp.mkdir(parents=True, exist_ok=True)
            print(json.dumps({"memory_30min": memory_30min(tmp)}))
        return
    report = {"real_log": real_log(Path(args.config))}
    print(json.dumps(report, indent=2))
    if not args.skip_long:
        with tempfile.TemporaryDirectory() as d:
            tmp = Path(args.out or d)
            tmp.mkdir(parents=True, exist_ok=True)
            report["batch_10min"] = batch_10min(tmp)
            print(json.dumps(report["batch_10min"], indent=2))
            # a fresh process: one whose heap already grew (the batch job above) hides any growth
            proc = subprocess.run([sys.executable, __file__, "--memory-only", "--out", str(tmp)],
                                  capture_output=True, text=True, check=True)
            report.update(json.loads(proc.stdout.strip().splitlines()[-1]))
            print(json.dumps(report["memory_30min"], indent=2))
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
