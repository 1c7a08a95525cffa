"""A/B of an estimator's speed against another git revision, in one process, on the real Go1 log.

    python benchmarks/speed_ab.py REV [--estimator ekf] [--passes 3] [--slice 1200] [--config FILE] [LOG.mcap]

On a shared machine two runs a few seconds apart can differ by 20 % (``fgquad run``'s
real-time factor for the same code ranged over 14.7-22.1x in one afternoon here), which hides
the few per cent a change is worth. So this imports both versions into the same process: the
revision's ``fgquad`` package is extracted (``git archive``) into a temporary folder and
renamed ``fgquad_base`` (its imports rewritten), each version reads the log with its own reader,
builds the estimator with its own config and robot, and runs it over the first 30 % of the stream
untimed. Then the rest is cut into slices of ``--slice`` messages, and each slice is timed for
the revision's estimator, the working tree's and ``gtsam_inekf`` in turn (the order alternating
between slices). Per pass it prints the median over the slices of new/base and of each against
``gtsam_inekf``: slices milliseconds apart see the same machine. A null comparison (``HEAD``
against an unchanged tree) read new/base 1.016, and 1.010 against a revision whose changes were
outside the hot path: the working tree reads 1-2 % slow, so only a difference beyond ~3 % means
something. (The peer had shared the working tree's messages at first; that read 1.022.)

numba compiles the revision's kernels in the temporary folder on first use (a few seconds, not
timed). Run from the repository root.
"""

from __future__ import annotations

import argparse
import importlib
import re
import statistics
import subprocess
import sys
import tarfile
import tempfile
import time
from collections.abc import Callable
from io import BytesIO
from pathlib import Path
from typing import Any

from estimator_speed import config_robot_reader  # this script's folder is on sys.path

ROOT = Path(__file__).resolve().parents[1]
BASE = "fgquad_base"


def extract_revision(rev: str, into: Path) -> None:
    """``fgquad/`` of ``rev`` as the package ``fgquad_base`` in ``into``, its own imports pointing at itself."""
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", rev, "fgquad"], check=True, capture_output=True).stdout
    with tarfile.open(fileobj=BytesIO(archive)) as tar:
        tar.extractall(into, filter="data")
    (into / "fgquad").rename(into / BASE)
    imports = re.compile(r"\b(from|import) fgquad(\.| )")
    for path in (into / BASE).rglob("*.py"):
        text = path.read_text()
        path.write_text(imports.sub(rf"\1 {BASE}\2", text).replace('"fgquad.', f'"{BASE}.'))


def setup(package: str, log: Path, config_path: Path) -> tuple[Callable[[str], Any], list]:
    """The package's estimator factory (name -> process) with the config ``fgquad run`` makes for the log, and the
    log's measurements as the package's own reader gives them (ground truth dropped)."""
    config, robot, reader = config_robot_reader(log, config_path, package)
    make_estimator = importlib.import_module(f"{package}.estimators.base").make_estimator
    return lambda name: make_estimator(name, config, robot).process, list(reader)


def one_pass(runs: dict[str, tuple[Callable, list]], slice_messages: int, warm_fraction: float = 0.3) -> dict[str, list[float]]:
    """Seconds per slice for each run (label -> (process, its stream)), slices interleaved."""
    n = min(len(stream) for _, stream in runs.values())
    start = int(warm_fraction * n)
    for process, stream in runs.values():
        for m in stream[:start]:
            process(m)
    labels = list(runs)
    times: dict[str, list[float]] = {label: [] for label in labels}
    clock = time.perf_counter
    for k, i in enumerate(range(start, n - slice_messages + 1, slice_messages)):
        for label in labels if k % 2 == 0 else labels[::-1]:
            process, stream = runs[label]
            part = stream[i : i + slice_messages]
            t0 = clock()
            for m in part:
                process(m)
            times[label].append(clock() - t0)
    return times


def main() -> None:
    from fgquad.datasets import go1_square_log

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("rev", help="the git revision to compare the working tree with (e.g. HEAD~1)")
    ap.add_argument("log", nargs="?", default=None)
    ap.add_argument("--estimator", default="ekf")
    ap.add_argument("--passes", type=int, default=3)
    ap.add_argument("--slice", type=int, default=1200, help="messages per slice")
    ap.add_argument("--config", default=str(ROOT / "configs" / "go1_square.yaml"))
    args = ap.parse_args()
    log = Path(args.log) if args.log else Path(go1_square_log())
    with tempfile.TemporaryDirectory() as tmp:
        extract_revision(args.rev, Path(tmp))
        sys.path.insert(0, tmp)
        base_make, base_stream = setup(BASE, log, Path(args.config))
        new_make, new_stream = setup("fgquad", log, Path(args.config))
        _, peer_stream = setup("fgquad", log, Path(args.config))  # its own copy: no run shares its messages with another
        ratios: dict[str, list[float]] = {"new/base": [], "base/gtsam_inekf": [], "new/gtsam_inekf": []}
        for p in range(args.passes):
            runs = {"base": (base_make(args.estimator), base_stream), "new": (new_make(args.estimator), new_stream),
                    "gtsam_inekf": (new_make("gtsam_inekf"), peer_stream)}
            t = one_pass(runs, args.slice)
            for key, values in ratios.items():
                a, b = key.split("/")
                values.append(statistics.median(x / y for x, y in zip(t[a], t[b])))
            print(f"pass {p}: " + "  ".join(f"{key} {v[-1]:.3f}" for key, v in ratios.items()) + f"  ({len(t['new'])} slices)",
                  flush=True)
        print(f"{args.estimator}, {args.rev} against the working tree, median of {args.passes} passes: "
              + "  ".join(f"{key} {statistics.median(v):.3f}" for key, v in ratios.items()))


if __name__ == "__main__":
    main()
