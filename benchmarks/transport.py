"""Full-transport reconstruction at the paper's Fig. 2 size, against a faithful per-pixel port.

Camera 256x256, projector grid 256x256, 1000 Bernoulli patterns (+ held-out patterns) on the
simulated card scene, noise-free. Measured in one run:
  - ``dualpix reconstruct`` as a whole command, default settings (ROMP 15 x 10, spatial basis):
    wall time, CPU seconds and peak memory (of the process and its children);
  - relighting error on the held-out patterns (``dualpix validate``);
  - the reference: the straightforward port of the paper (spatial basis, ROMP 15 x 10), one
    pixel at a time, correlating with every cell each iteration and solving least squares
    afresh, timed on a random sample of lit pixels and extrapolated to all lit pixels. Its
    relighting error on the held-out patterns is measured on that sample, and so is the
    command's (from the transport it wrote), so the two errors compare like with like.
Scenes: interreflection off and on (``--scene card``, the default, or ``--scene corner``),
each reconstructed by the default (sparse cells plus the global part) and with
``--no-global-light`` (sparse rows only, the paper's Eq. 8 and the default before the global
part). Beside the held-out random halves, every row relights structured patterns (two half
planes, a checker, a spot, a photograph), the held-out random halves and the flood against the
scene's true T, over all camera pixels (``relight %`` is against the scan's photographs, as
``dualpix validate`` measures it: with camera noise, that includes the photographs' own).
``--noise F`` adds camera noise: Gaussian, F x the brightest half-lit pixel,
to every image of the scan.
``--pattern-family`` scans with another family's rows (``hadamard-scrambled``: any grid, and
``dualpix reconstruct`` takes its products through the fast transform); the reference port
uses the same rows.
The load average is printed with every row: timings on a shared machine are only as good as
the load lets them be. Prints a table, then one JSON line with every figure.

    pip install -e . && python benchmarks/transport.py [--camera 256 --grid 256 --patterns 1000]
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from dualpix.io.acquisition_file import read_acquisition
from dualpix.io.acquisition_writer import AcquisitionWriter
from dualpix.patterns import FAMILIES, PatternSet, bernoulli_signs, halves, pack_signs
from dualpix.reconstruction.solvers import comparable_group
from dualpix.reconstruction.transport.light_transport import load_transports
from dualpix_sim.scenes import fit_to_region, load_scene
from dualpix_sim.transport_scene import SCENES, make_scene

HELD_OUT = 20
REFERENCE_SAMPLE = 100
BATCH = 50


def write_scan(path: Path, scene, patterns: PatternSet, noise: float) -> None:
    """Camera images of ``scene`` under both halves of every pattern, with Gaussian noise of
    ``noise`` x the brightest half-lit pixel (0: noise-free). The held-out rows are the seed's
    Bernoulli rows for every family, as ``dualpix scan`` makes them."""
    grid = scene.projector_shape
    camera = scene.camera_shape
    seed = patterns.seed
    signs = patterns.signs()
    held = bernoulli_signs(seed, grid, HELD_OUT, start=patterns.count)
    rng = np.random.default_rng(seed)
    sigma = noise * float(scene.render(np.full(grid[0] * grid[1], 0.5)).max())
    with AcquisitionWriter(
        path, "transport", grid, seed, patterns, camera, None, pack_signs(held)
    ) as writer:
        writer.write_dataset("dark", np.zeros(camera, np.float32))
        for rows, append in ((signs, writer.append), (held, writer.append_validation)):
            for start in range(0, len(rows), BATCH):
                batch = rows[start : start + BATCH]
                lit = np.stack([halves(r, grid)[0].ravel() for r in batch], axis=1)
                up = scene.render(lit.astype(np.float64))
                down = scene.render(1.0 - lit)
                if sigma:
                    up = up + rng.normal(0.0, sigma, up.shape)
                    down = down + rng.normal(0.0, sigma, down.shape)
                for j in range(len(batch)):
                    append(up[:, j].reshape(camera), down[:, j].reshape(camera))


PEAK = """
import resource, runpy, sys
sys.argv = ["dualpix", *sys.argv[1:]]
try:
    runpy.run_module("dualpix", run_name="__main__")
finally:
    usage = [resource.getrusage(w) for w in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN)]
    cpu = sum(u.ru_utime + u.ru_stime for u in usage)
    print(f"peak-kib {max(u.ru_maxrss for u in usage)} cpu-s {cpu}", file=sys.stderr)
"""


def run(command: list[str]) -> tuple[float, float, float, str]:
    """Wall seconds, peak RSS in GiB and CPU seconds (its own and its children's) and stdout of
    a dualpix command run in a fresh process. On a shared machine the CPU seconds compare two
    rows where the wall seconds cannot (they depend on what else ran)."""
    started = time.perf_counter()
    done = subprocess.run(
        [sys.executable, "-c", PEAK, *command], capture_output=True, text=True, check=False
    )
    seconds = time.perf_counter() - started
    if done.returncode != 0:
        raise SystemExit(f"dualpix {' '.join(command)} failed: {done.stderr.strip()}")
    _, peak, _, cpu = done.stderr.strip().splitlines()[-1].split()
    return seconds, int(peak) / 2**20, float(cpu), done.stdout


def reference(scene, patterns: PatternSet) -> tuple[np.ndarray, np.ndarray, float]:
    """The faithful port on a random sample of lit pixels: the sample, its rows of T and the
    seconds per pixel. Full correlations and a fresh least-squares solve every iteration."""
    signs = patterns.signs().astype(np.float64)
    lit = scene.lit_pixels()
    sample = np.random.default_rng(0).choice(lit, min(REFERENCE_SAMPLE, len(lit)), replace=False)
    rows = np.zeros((len(sample), signs.shape[1]))
    started = time.perf_counter()
    for row, t in zip(rows, scene.rows(sample), strict=True):
        y = signs @ t
        support: list[int] = []
        residual = y.copy()
        for _ in range(10):
            u = np.abs(signs.T @ residual)
            u[support] = 0
            top = np.argsort(-u)[:150]
            group = top[comparable_group(u[top], 15)]
            support.extend(group.tolist())
            x, *_ = np.linalg.lstsq(signs[:, support], y, rcond=None)
            residual = y - signs[:, support] @ x
            if len(support) >= 150:
                break
        row[support] = x
    return sample, rows, (time.perf_counter() - started) / len(sample)


def held_out(scan: Path, sample: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The held-out patterns' positive halves (V, n) and the sample's photographs (V, s)."""
    acquisition = read_acquisition(scan)
    held = acquisition.validation
    signs = held.signs(acquisition.pixels, np.int8)
    lights = np.stack([halves(row, acquisition.pattern_shape)[0].ravel() for row in signs])
    photos = held.positive.reshape(len(signs), -1)[:, sample] - acquisition.dark.ravel()[sample]
    return lights.astype(np.float64), photos


def structured_lights(grid: tuple[int, int]) -> np.ndarray:
    """Two half planes, a checker of 8 x 8 squares, a spot and a photograph, (5, h*w)."""
    yy, xx = np.mgrid[: grid[0], : grid[1]]
    photo = fit_to_region(load_scene("camera"), grid[1], grid[0])
    lights = [
        xx < grid[1] // 2,
        yy < grid[0] // 3,
        (xx * 8 // grid[1] + yy * 8 // grid[0]) % 2 == 0,
        (xx - grid[1] / 3) ** 2 + (yy - grid[0] / 2) ** 2 < (grid[0] / 10) ** 2,
        photo,
    ]
    return np.stack([np.asarray(light, dtype=np.float64).ravel() for light in lights])


def relative_error(estimate: np.ndarray, measured: np.ndarray) -> float:
    return float(np.linalg.norm(estimate - measured) / np.linalg.norm(measured))


def load() -> float:
    return os.getloadavg()[0]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--camera", type=int, default=256)
    parser.add_argument("--grid", type=int, default=256)
    parser.add_argument("--patterns", type=int, default=1000)
    parser.add_argument("--scene", choices=SCENES, default="card")
    parser.add_argument("--noise", type=float, default=0.0)
    parser.add_argument("--pattern-family", choices=FAMILIES, default="bernoulli")
    parser.add_argument(
        "--interreflection", choices=("both", "on", "off"), default="both", help="scenes to run"
    )
    args = parser.parse_args()
    scenes_run = {"both": ("off", "on"), "on": ("on",), "off": ("off",)}[args.interreflection]
    cases = [
        (label, strength, model)
        for label, strength in (("off", 0.0), ("on", None))
        if label in scenes_run
        for model in ("global", "sparse")
    ]
    rows = []
    print(
        f"{'interrefl.':>10} {'model':>7} | {'lit px':>7} {'seconds':>8} {'CPU s':>7} "
        f"{'peak GiB':>8} "
        f"{'load':>5} | {'relight %':>9} {'vs T %':>7} {'struct. %':>9} {'flood %':>7} "
        f"{'sample %':>8} | "
        f"{'reference s':>11} {'sample %':>8} {'speed-up':>8}"
    )
    with tempfile.TemporaryDirectory() as workdir:
        work = Path(workdir)
        scenes = {}
        structured = structured_lights((args.grid, args.grid))
        for label, strength, model in cases:
            if label not in scenes:
                options = {} if strength is None else {"interreflection": strength}
                scene = make_scene(
                    args.scene, (args.camera, args.camera), (args.grid, args.grid), **options
                )
                scan = work / f"scan-{label}.h5"
                patterns = PatternSet(args.pattern_family, (args.grid, args.grid), args.patterns, 1)
                write_scan(scan, scene, patterns, args.noise)
                sample, reference_rows, per_pixel = reference(scene, patterns)
                lights, photos = held_out(scan, sample)
                reference_error = relative_error(lights @ reference_rows.T, photos)
                scenes[label] = (scene, scan, sample, lights, photos, per_pixel, reference_error)
            scene, scan, sample, lights, photos, per_pixel, reference_error = scenes[label]
            out = work / f"T-{label}-{model}.npz"
            started_load = load()
            options = ["--no-global-light"] if model == "sparse" else []
            seconds, peak, cpu, text = run(
                ["reconstruct", str(scan), "--out", str(out), "--json", *options]
            )
            pixels = json.loads(text.strip().splitlines()[-1])["pixels_per_basis"]
            *_, text = run(["validate", str(out), str(scan), "--json"])
            report = json.loads(text.strip().splitlines()[-1])
            (transport,) = load_transports(out)
            relit = np.stack([transport.relight(light).ravel()[sample] for light in lights])
            ours = relative_error(relit, photos)
            flood = np.ones(args.grid * args.grid)
            structured_error = relative_error(
                np.stack([transport.relight(light).ravel() for light in structured]),
                scene.render(structured.T).T,
            )
            flood_error = relative_error(transport.relight(flood).ravel(), scene.render(flood))
            random_error = relative_error(
                np.stack([transport.relight(light).ravel() for light in lights]),
                scene.render(lights.T).T,
            )
            lit = len(scene.lit_pixels())
            row = {
                "interreflection": label,
                "model": model,
                "lit_pixels": lit,
                "seconds": seconds,
                "cpu_seconds": cpu,
                "peak_gib": peak,
                "load_average": max(started_load, load()),
                "relight_error_pct": 100 * report["relative_error"],
                "psnr_db": report["psnr_db"],
                "random_truth_error_pct": 100 * random_error,
                "structured_error_pct": 100 * structured_error,
                "flood_error_pct": 100 * flood_error,
                "sample_error_pct": 100 * ours,
                "reference_seconds": per_pixel * lit,
                "reference_sample_error_pct": 100 * reference_error,
                "speedup": per_pixel * lit / seconds,
                "pixels_per_basis": pixels,
            }
            rows.append(row)
            print(
                f"{label:>10} {model:>7} | {lit:>7} {seconds:>8.1f} {cpu:>7.1f} {peak:>8.2f} "
                f"{row['load_average']:>5.2f} | {row['relight_error_pct']:>9.2f} "
                f"{row['random_truth_error_pct']:>7.2f} {row['structured_error_pct']:>9.2f} "
                f"{row['flood_error_pct']:>7.2f} "
                f"{row['sample_error_pct']:>8.2f} | {row['reference_seconds']:>11.0f} "
                f"{row['reference_sample_error_pct']:>8.2f} {row['speedup']:>7.1f}x",
                flush=True,
            )
    rounded = [{k: round(v, 3) if isinstance(v, float) else v for k, v in r.items()} for r in rows]
    size = {
        "camera": args.camera,
        "grid": args.grid,
        "patterns": args.patterns,
        "scene": args.scene,
        "noise": args.noise,
        "pattern_family": args.pattern_family,
    }
    print(json.dumps({"benchmark": "transport", **size, "rows": rounded}))


if __name__ == "__main__":
    main()
