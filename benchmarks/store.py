"""What durability costs a scan: the acquisition writer's flush with fsync against the same flush
without it (the baseline, measured in the same run), and the share of a 60 Hz scan's time.

A 60 Hz projector shows 30 pattern pairs a second; fsync's share is its own time per flush of
64 patterns over the 2.1 s those take at that rate (the writer flushes at 64 patterns or once a
second, so shorter flushes at the same cost per byte).
Also the time to lay out a file whole at creation (its space held from the start).

    python benchmarks/store.py [--rounds N]
"""

import argparse
import json
import os
import tempfile
import time
from pathlib import Path
from unittest import mock

import numpy as np

from dualpix.io.acquisition_writer import FLUSH_PATTERNS, AcquisitionWriter
from dualpix.patterns import PatternSet

CASES = (
    ("single-pixel 128x128", (128, 128), (), 6554),
    ("transport camera 128x128", (64, 64), (128, 128), 1000),
    ("transport camera 256x256", (256, 256), (256, 256), 1000),
)


def _flush_seconds(folder: Path, grid, measurement, count, rounds, sync: bool) -> tuple:
    started = time.perf_counter()
    writer = AcquisitionWriter(
        folder / f"{sync}.h5",
        "transport" if measurement else "single-pixel",
        grid,
        1,
        PatternSet("bernoulli", grid, count, 1),
        measurement,
    )
    layout = time.perf_counter() - started
    reading = np.ones(measurement, np.float32)
    times = []
    patcher = mock.patch("dualpix.io.acquisition_writer.os.fsync") if not sync else None
    with patcher or _nothing():
        for _ in range(rounds):
            for _ in range(FLUSH_PATTERNS):
                writer._main.append(reading, reading)
            started = time.perf_counter()
            writer.flush()
            times.append(time.perf_counter() - started)
        writer.close()
    return float(np.median(times)), layout


class _nothing:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=15)
    args = parser.parse_args()
    rows = []
    with tempfile.TemporaryDirectory(dir=Path.cwd()) as folder:
        for name, grid, measurement, count in CASES:
            plain, _ = _flush_seconds(Path(folder), grid, measurement, count, args.rounds, False)
            synced, layout = _flush_seconds(
                Path(folder), grid, measurement, count, args.rounds, True
            )
            rows.append(
                {
                    "case": name,
                    "flush_ms": round(plain * 1e3, 2),
                    "flush_fsync_ms": round(synced * 1e3, 2),
                    # fsync's own cost over the time those 64 patterns take at 30 pairs/s
                    "fsync_share_of_60hz_scan_percent": round(
                        100 * (synced - plain) / (FLUSH_PATTERNS / 30), 2
                    ),
                    "layout_s": round(layout, 2),
                }
            )
    print(f"load average {os.getloadavg()[0]:.2f}, median of {args.rounds} flushes of 64 patterns")
    print(f"{'case':<28} {'flush ms':>9} {'+fsync ms':>10} {'fsync/scan':>11} {'layout s':>9}")
    for row in rows:
        print(
            f"{row['case']:<28} {row['flush_ms']:>9.2f} {row['flush_fsync_ms']:>10.2f} "
            f"{row['fsync_share_of_60hz_scan_percent']:>10.2f}% {row['layout_s']:>9.2f}"
        )
    print(json.dumps({"benchmark": "store", "load": os.getloadavg()[0], "rows": rows}))


if __name__ == "__main__":
    main()
