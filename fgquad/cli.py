"""fgquad command line: parse, call the library, print. Heavy imports live inside commands."""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from fgquad.errors import FgquadError

log = logging.getLogger("fgquad")


# ----------------------------------------------------------------------------- helpers


def _console() -> Any:
    from rich.console import Console

    return Console(stderr=True)


@contextmanager
def _progress(total_s: float, label: str) -> Iterator[Any]:
    """A rich progress bar over log time; yields a callback taking elapsed log time [s]."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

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


def _load_config(path: str | None) -> Any:
    from fgquad.config import load_config

    return load_config(path)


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
    if args.out:
        from fgquad.config import write_resolved

        out = Path(args.out)
        write_resolved(_load_config(args.config), out)
        (out / "info.json").write_text(json.dumps({"log": summary.path, "duration_s": summary.duration_s, "topics": rows}, indent=2))
    return 0


def cmd_simulate(args: argparse.Namespace) -> int:
    from fgquad.config import load_config, write_resolved
    from fgquad.sim import simulate

    config = load_config(args.scenario or args.config)
    out = Path(args.out)
    t0 = time.perf_counter()
    result = simulate(config, out, seed=args.seed)
    write_resolved(config, out.parent)
    print(f"wrote {out} ({result.duration_s:.1f} s of log, path {result.path_length_m:.2f} m) in {time.perf_counter() - t0:.1f} s")
    return 0


def cmd_run(args: argparse.Namespace) -> int:
    from fgquad import pipeline

    config = _load_config(args.config)
    names = pipeline.estimator_names(args.estimators, online_only=True)
    return _run_and_report(args.log, config, names, Path(args.out))


def cmd_batch(args: argparse.Namespace) -> int:
    config = _load_config(args.config)
    return _run_and_report(args.log, config, ["batch"], Path(args.out))


def _run_and_report(log: str, config: Any, names: list[str], out: Path) -> int:
    from fgquad import pipeline

    output = pipeline.run(log, config, names, _progress, stream_to=out)
    pipeline.write_summary(output, out, config)
    for name, res in output.results.items():
        t = res.timing()
        if "shared_with" in res.summary:
            speed = f"computed inside {res.summary['shared_with']} (its time is counted there)"
        elif "derived_from" in res.summary:
            speed = f"from {res.summary['derived_from']}"
        else:
            speed = (f"update p50 {t['update_ms_p50']:.3f} ms / p99 {t['update_ms_p99']:.3f} ms, "
                     f"{t['realtime_factor']:.1f}x real time")
        print(f"{name:>16}: {res.n_outputs} outputs at {t['output_rate_hz']:.0f} Hz, {speed}  {json.dumps(res.summary, default=str)}")
    total = sum(r.total_time_s for r in output.results.values())
    if total > 0:
        print(f"all together: {output.log_duration_s / total:.1f}x real time ({total:.1f} s for {output.log_duration_s:.1f} s of log)")
    print(f"reader: {json.dumps(output.reader_stats)}")
    print(f"wrote {', '.join(str(out / f'{n}.tum') for n in output.results)}, {out / 'estimates.mcap'} and {out / 'summary.json'}")
    return 0


def cmd_compare(args: argparse.Namespace) -> int:
    from fgquad import pipeline

    config = _load_config(args.config)
    names = pipeline.estimator_names(args.estimators)
    metrics = pipeline.compare(args.log, config, names, args.out, _progress)
    _print_metrics(metrics)
    print(f"wrote {Path(args.out) / 'metrics.json'} and {Path(args.out) / 'report.md'}")
    return 0


def cmd_evaluate(args: argparse.Namespace) -> int:
    from fgquad import pipeline
    from fgquad.config import write_resolved
    from fgquad.io.tum import read_tum

    config = _load_config(args.config)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    write_resolved(config, out)
    reference = read_tum(args.reference)
    estimates = {Path(p).stem: read_tum(p) for p in args.estimates}
    metrics = pipeline.score(reference, estimates, {}, config, out, str(args.reference))
    _print_metrics(metrics)
    print(f"wrote {out / 'metrics.json'} and {out / 'report.md'}")
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    from fgquad import pipeline
    from fgquad.sim import simulate

    t0 = time.perf_counter()
    config = _load_config(args.config)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    log_path = out / "demo.mcap"
    _console().print(f"simulating the default scenario into {log_path} ...")
    simulate(config, log_path)
    names = pipeline.estimator_names(args.estimators)
    metrics = pipeline.compare(log_path, config, names, out, _progress)
    _print_metrics(metrics)
    print(f"wrote {out / 'report.md'}; demo took {time.perf_counter() - t0:.1f} s")
    return 0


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

    p = sub.add_parser("run", help="stream a log through the online estimators")
    p.add_argument("log")
    common(p, "out/run", True)
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("batch", help="re-optimise a whole log offline (full-batch Levenberg-Marquardt over the graph's factors)")
    p.add_argument("log")
    common(p, "out/batch", False)
    p.set_defaults(func=cmd_batch)

    p = sub.add_parser("compare", help="run estimators on a log and score them against its ground truth")
    p.add_argument("log")
    common(p, "out/compare", True)
    p.set_defaults(func=cmd_compare)

    p = sub.add_parser("evaluate", help="score TUM trajectories against a reference TUM file")
    p.add_argument("reference")
    p.add_argument("estimates", nargs="+")
    common(p, "out/evaluate", False)
    p.set_defaults(func=cmd_evaluate)

    p = sub.add_parser("demo", help="simulate the default scenario and compare every estimator on it")
    common(p, "out/demo", True)
    p.set_defaults(func=cmd_demo)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    try:
        return int(args.func(args) or 0)
    except FgquadError as exc:
        print(f"fgquad: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("fgquad: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
