"""Where the ekf's time goes on the real Go1 log: per message type and per front-end stage.

    python benchmarks/ekf_profile.py [LOG.mcap] [--config FILE] [--passes 3]

The log is read once into memory; an ``ekf`` is built the way ``fgquad run`` builds it and fed the first
30 % of the stream untimed (the static start, the warm-up). Then, per pass, a fresh ekf runs the rest:

1. timed per message, summed by message type and divided by the IMU samples (so the columns add up to the
   time per IMU sample that ``estimator_speed.py`` reports, plus the timer's own ~0.1 µs per message);
2. with timing wrappers around the front end's and the ekf's per-sample methods, each method's time per
   IMU sample (nested: a method's time includes the methods it calls). The wrappers cost ~0.2 µs per call,
   so this column is for shares, not for absolute times.

On a shared machine the absolute times move by ±15 % between passes; compare shares within one pass, and
changes with ``speed_ab.py``.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path
from typing import Any

from estimator_speed import (  # this script's folder is on sys.path
    DEFAULT_CONFIG,
    load_stream,
    run_config,
)

from fgquad.datasets import go1_square_log

WARM_FRACTION = 0.3


def _methods() -> list[tuple[Any, str]]:
    """(class, method) pairs timed in 2., outermost first."""
    from fgquad.estimators.ekf import LegOdometryEkf
    from fgquad.frontend.bridge import LegYawBias
    from fgquad.frontend.contact import ContactDetector
    from fgquad.frontend.frontend import FrontEnd
    from fgquad.frontend.leg_velocity import LegOdometry

    return [
        (FrontEnd, "_on_joints"), (LegOdometry, "update"), (ContactDetector, "contacts"), (ContactDetector, "on_joints"),
        (LegYawBias, "update"), (FrontEnd, "_on_imu"), (ContactDetector, "on_force"), (LegOdometryEkf, "_on_leg"),
        (LegOdometryEkf, "_on_imu"),
    ]  # fmt: skip


def _wrapped(totals: dict[str, float]) -> Callable[[], None]:
    """Wrap every method of :func:`_methods` to add its time to ``totals``; returns the function that unwraps them."""
    clock = time.perf_counter
    originals = []
    for cls, name in _methods():
        original = getattr(cls, name)
        key = f"{cls.__name__}.{name}"

        def timed(*args: Any, _f: Callable = original, _key: str = key, **kwargs: Any) -> Any:
            t0 = clock()
            out = _f(*args, **kwargs)
            totals[_key] += clock() - t0
            return out

        setattr(cls, name, timed)
        originals.append((cls, name, original))

    def unwrap() -> None:
        for cls, name, original in originals:
            setattr(cls, name, original)

    return unwrap


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("log", nargs="?", default=str(go1_square_log()))
    parser.add_argument("--config", default=str(DEFAULT_CONFIG))
    parser.add_argument("--passes", type=int, default=3)
    args = parser.parse_args()
    from fgquad.estimators.base import make_estimator
    from fgquad.measurements import ImuSample

    stream, _, _ = load_stream(Path(args.log), Path(args.config))
    config, robot = run_config(Path(args.log), Path(args.config))
    start = int(WARM_FRACTION * len(stream))
    timed = stream[start:]
    n_imu = sum(isinstance(m, ImuSample) for m in timed)
    clock = time.perf_counter
    for k in range(args.passes):
        process = make_estimator("ekf", config, robot).process
        for m in stream[:start]:
            process(m)
        by_type: dict[str, float] = defaultdict(float)
        counts: dict[str, int] = defaultdict(int)
        for m in timed:
            t0 = clock()
            process(m)
            by_type[type(m).__name__] += clock() - t0
            counts[type(m).__name__] += 1
        total = sum(by_type.values())
        parts = ", ".join(f"{name} {t / n_imu * 1e6:.1f} ({counts[name] / n_imu:.0f} per IMU sample)" for name, t in by_type.items())
        print(f"pass {k}: {total / n_imu * 1e6:.1f} us per IMU sample: {parts}")
    totals: dict[str, float] = defaultdict(float)
    process = make_estimator("ekf", config, robot).process
    for m in stream[:start]:
        process(m)
    unwrap = _wrapped(totals)
    try:
        for m in timed:
            process(m)
    finally:
        unwrap()
    print("per method, wrapped (nested; us per IMU sample):")
    for key, t in sorted(totals.items(), key=lambda kv: -kv[1]):
        print(f"  {key:32s} {t / n_imu * 1e6:6.1f}")


if __name__ == "__main__":
    sys.exit(main())
