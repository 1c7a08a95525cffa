"""Decode throughput of the MCAP LogReader on the real Go1 log [messages/s].

    python benchmarks/decode_throughput.py [LOG.mcap] [--repeat N]

Times full passes of LogReader (decode + typed conversion + ordering) and, as a
baseline in the same process, a pass of the raw mcap_ros2 decoder alone, so the ratio
is meaningful on a noisy machine.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from fgquad.datasets import go1_square_log

DEFAULT_LOG = go1_square_log()


def _raw_pass(path: Path) -> int:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        return sum(1 for _ in reader.iter_decoded_messages(log_time_order=True))


def _reader_pass(path: Path) -> int:
    from fgquad.config import load_config
    from fgquad.io.reader import LogReader

    cfg = load_config()
    reader = LogReader(path, cfg.topics, [f.name for f in cfg.robot.feet])
    return sum(1 for _ in reader)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("log", nargs="?", default=str(DEFAULT_LOG))
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    path = Path(args.log)
    best: dict[str, float] = {}
    for _ in range(args.repeat):
        for name, fn in (("mcap_ros2 raw decode", _raw_pass), ("fgquad LogReader", _reader_pass)):
            t0 = time.perf_counter()
            n = fn(path)
            rate = n / (time.perf_counter() - t0)
            best[name] = max(best.get(name, 0.0), rate)
    for name, rate in best.items():
        print(f"{name:>22}: {rate:10.0f} msg/s (best of {args.repeat}, {n} messages)")
    print(f"LogReader / raw decode: {best['fgquad LogReader'] / best['mcap_ros2 raw decode']:.2f}")


if __name__ == "__main__":
    main()
