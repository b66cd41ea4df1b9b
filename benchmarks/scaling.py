"""How transport reconstruction grows: seconds and peak memory against each size in turn.

From a base problem (camera 64x64, grid 64x64, 500 patterns, the simulated card scene with its
default interreflection, noise-free), one size grows at a time: camera pixels, projector cells
(the pattern grid) and patterns, four sizes each. Each point is ``dualpix reconstruct`` with its
default settings as a whole command in a fresh process (its wall time and peak RSS). The growth
exponent of each is the slope of log(seconds) on log(size). Prints a table, writes a PNG plot
(``--plot``, needs matplotlib from the ``bench`` extra) and prints one JSON line last.

    pip install -e '.[bench]' && python benchmarks/scaling.py [--plot scaling.png]
"""

import argparse
import json
import os
import tempfile
from pathlib import Path

import numpy as np
from transport import run, write_scan

from dualpix_sim.transport_scene import make_scene

BASE = {"camera": 64, "grid": 64, "patterns": 500}
SIZES = {
    "camera": [32, 64, 128, 256],
    "grid": [32, 64, 128, 256],
    "patterns": [250, 500, 1000, 2000],
}
COUNTS = {"camera": "camera pixels", "grid": "projector cells", "patterns": "patterns"}


def measure(camera: int, grid: int, patterns: int, work: Path) -> dict:
    scene = make_scene("card", (camera, camera), (grid, grid))
    scan = work / f"scan-{camera}-{grid}-{patterns}.h5"
    write_scan(scan, scene, patterns)
    load = os.getloadavg()[0]
    seconds, peak, _ = run(["reconstruct", str(scan), "--out", str(work / "T.npz"), "--quiet"])
    scan.unlink()
    return {
        "camera": camera,
        "grid": grid,
        "patterns": patterns,
        "lit_pixels": len(scene.lit_pixels()),
        "seconds": seconds,
        "peak_gib": peak,
        "load_average": max(load, os.getloadavg()[0]),
    }


def exponent(sizes: list[float], values: list[float]) -> float:
    """The slope of log(value) against log(size): value ~ size ** slope."""
    return float(np.polyfit(np.log(sizes), np.log(values), 1)[0])


def plot(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(1, 2, figsize=(10, 4))
    for varied in SIZES:
        points = [r for r in rows if r["varied"] == varied]
        relative = [r["count"] / points[0]["count"] for r in points]
        for axis, key in zip(axes, ("seconds", "peak_gib"), strict=True):
            axis.loglog(relative, [r[key] for r in points], "o-", label=COUNTS[varied])
    for axis, label in zip(axes, ("seconds", "peak memory (GiB)"), strict=True):
        axis.set_xlabel("size / smallest size")
        axis.set_ylabel(label)
        axis.grid(True, which="both", alpha=0.3)
        axis.legend()
    figure.suptitle("dualpix reconstruct (transport): growth with each size")
    figure.tight_layout()
    figure.savefig(path, dpi=120)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--plot", type=Path, default=Path("scaling.png"))
    args = parser.parse_args()
    rows = []
    print(
        f"{'grows':>15} | {'camera':>6} {'grid':>5} {'patterns':>8} | {'lit px':>7} "
        f"{'seconds':>8} {'peak GiB':>8} {'load':>5}"
    )
    with tempfile.TemporaryDirectory() as workdir:
        for varied, sizes in SIZES.items():
            for size in sizes:
                row = measure(**{**BASE, varied: size}, work=Path(workdir))
                count = size * size if varied in ("camera", "grid") else size
                row.update(varied=varied, count=count)
                rows.append(row)
                print(
                    f"{COUNTS[varied]:>15} | {row['camera']:>6} {row['grid']:>5} "
                    f"{row['patterns']:>8} | {row['lit_pixels']:>7} {row['seconds']:>8.1f} "
                    f"{row['peak_gib']:>8.2f} {row['load_average']:>5.2f}",
                    flush=True,
                )
    growth = {}
    for varied in SIZES:
        points = [r for r in rows if r["varied"] == varied]
        counts = [r["count"] for r in points]
        growth[varied] = {
            "seconds": exponent(counts, [r["seconds"] for r in points]),
            "peak_gib": exponent(counts, [r["peak_gib"] for r in points]),
        }
        print(
            f"{COUNTS[varied]}: seconds ~ N^{growth[varied]['seconds']:.2f}, "
            f"peak memory ~ N^{growth[varied]['peak_gib']:.2f}"
        )
    plot(rows, args.plot)
    print(f"plot -> {args.plot}")
    rounded = [{k: round(v, 3) if isinstance(v, float) else v for k, v in r.items()} for r in rows]
    growth = {v: {k: round(e, 3) for k, e in g.items()} for v, g in growth.items()}
    print(json.dumps({"benchmark": "scaling", "base": BASE, "rows": rounded, "growth": growth}))


if __name__ == "__main__":
    main()
