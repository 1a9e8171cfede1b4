"""Capture-bag read throughput: frames/s of read_capture_bag on a development bag (median of N reads).

Usage: .venv/bin/python benchmarks/bag_read_throughput.py [BAG] [-n N]
Prints one line; writes nothing.
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from poseprobe_ros.bagio import read_capture_bag  # noqa: E402

DEFAULT_BAG = str(Path(__file__).resolve().parents[2] / "shared" / "bags" / "dtu_scan37_6view.mcap")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("bag", nargs="?", default=DEFAULT_BAG, help="capture bag (.mcap or rosbag2 directory)")
    parser.add_argument("-n", type=int, default=20, help="number of timed reads")
    args = parser.parse_args(argv)
    read_capture_bag(args.bag)  # warm the page cache and the decoder imports
    seconds, frames = [], 0
    for _ in range(args.n):
        start = time.perf_counter()
        bag = read_capture_bag(args.bag)
        seconds.append(time.perf_counter() - start)
        frames = len(bag.frames)
    median = statistics.median(seconds)
    print(
        f"{Path(args.bag).name}: {frames} frames (+{len(bag.ground_truth.eval_views)} held-out views) per read, "
        f"median {1000 * median:.1f} ms over {args.n} reads = {frames / median:.0f} frames/s"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
