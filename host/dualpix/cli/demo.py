"""``dualpix demo``: a whole single-pixel session on the simulator, with its quality measured.

It writes, in ``--out-dir``: the scan (``demo-scan.h5``), the simulated scene
(``demo-truth.png``), the reconstruction (``demo-reconstruction.png``) and one labelled figure
of both with their error map, solver, ratio, PSNR and times (``demo-figure.png``, with
matplotlib: ``pip install 'dualpix[figures]'``); it names every file it wrote, says which ones
replaced a previous run's, and what to run next.
"""

import shlex
import sys
import time
from pathlib import Path

from dualpix.errors import DualpixError
from dualpix.reconstruction.metrics import psnr

SCAN_NAME = "demo-scan.h5"
TRUTH_NAME = "demo-truth.png"
RECONSTRUCTION_NAME = "demo-reconstruction.png"
FIGURE_NAME = "demo-figure.png"


def run_demo(
    scene: str,
    size: tuple[int, int],
    ratio: float,
    seed: int,
    noise: str,
    out_dir: Path,
    solver: str = "tv",
    family: dict | None = None,
    progress: bool | None = None,
    text=None,
) -> dict:
    """Scan ``scene`` through the offscreen projector, reconstruct with ``solver``, write the
    PNGs and the figure, report PSNR. ``family``: the plan's pattern-family fields (family,
    order, share; default Bernoulli); ``progress``: the scan's progress on stderr (default:
    on); ``text``: where the summary goes (default stdout)."""
    import h5py

    from dualpix.acquisition.scan import ScanPlan, scan_single_pixel
    from dualpix.cli.figures import matplotlib_missing, truth_figure
    from dualpix.io.acquisition_file import read_acquisition
    from dualpix.io.atomic import check_output_folder
    from dualpix.io.images import save_image
    from dualpix.reconstruction.single_pixel import SinglePixelSettings, reconstruct_single_pixel

    text = sys.stdout if text is None else text
    out_dir = Path(out_dir)
    if not out_dir.is_dir():
        raise DualpixError(f"--out-dir {out_dir}: no such directory; create it or give another")
    settings = SinglePixelSettings(solver)
    plan = ScanPlan.from_ratio(size, ratio, seed, **(family or {}))
    paths = {
        name: check_output_folder(out_dir / name)
        for name in (SCAN_NAME, TRUTH_NAME, RECONSTRUCTION_NAME, FIGURE_NAME)
    }
    existed = {name for name, path in paths.items() if path.exists()}
    missing = matplotlib_missing()
    pixels = size[0] * size[1]
    url = f"sim://?scene={scene}&noise={noise}&seed={seed}"
    print(
        f"scanning {url}: {plan.count} {plan.family} patterns (ratio "
        f"{plan.count / pixels:.2f} of the {size[1]}x{size[0]} = {pixels} pixels) through the "
        "offscreen projector",
        file=sys.stderr,
    )
    summary = scan_single_pixel(
        plan,
        url,
        "offscreen",
        paths[SCAN_NAME],
        progress=True if progress is None else progress,
        overwrite=True,
    )
    started = time.perf_counter()
    result = reconstruct_single_pixel(read_acquisition(paths[SCAN_NAME]), settings)
    seconds = time.perf_counter() - started
    with h5py.File(paths[SCAN_NAME], "r") as handle:
        truth = handle["ground_truth/image"][()]
    quality = psnr(result.image, truth)
    save_image(paths[TRUTH_NAME], truth, (0.0, 1.0))
    save_image(paths[RECONSTRUCTION_NAME], result.image, (0.0, 1.0))
    written = [SCAN_NAME, TRUTH_NAME, RECONSTRUCTION_NAME]
    used = f"{result.patterns_used} of {plan.count} patterns"
    if missing is None:
        truth_figure(
            paths[FIGURE_NAME],
            truth,
            result.image,
            f"dualpix demo: scene {scene!r}, {size[1]}x{size[0]}, {plan.family} patterns, "
            f"noise {noise}, seed {seed}",
            [
                f"solver {solver}, {used}: ratio {result.patterns_used / pixels:.2f} "
                f"(patterns / pixels)",
                f"scan {summary.seconds:.1f} s, reconstruction {seconds:.2f} s",
            ],
        )
        written.append(FIGURE_NAME)
    print(
        f"scan {summary.seconds:.1f} s, reconstruction {seconds:.2f} s ({solver}, {used}): "
        f"PSNR {quality:.2f} dB against the simulated scene (higher is better; above 30 dB "
        "looks close)",
        file=text,
    )
    what = {
        SCAN_NAME: f"the scan: {plan.count} patterns, each as two frames, and their readings",
        TRUTH_NAME: "the simulated scene (ground truth), 8-bit PNG",
        RECONSTRUCTION_NAME: f"the reconstructed image ({solver}), 8-bit PNG",
        FIGURE_NAME: "truth, reconstruction and error map, with solver, ratio, PSNR and times",
    }
    names = {name: str(paths[name]) for name in written}
    width = max(len(n) for n in names.values())
    print("wrote:", file=text)
    for name in written:
        again = " (replaced the previous run's)" if name in existed else ""
        print(f"  {names[name]:<{width}}  {what[name]}{again}", file=text)
    if missing is not None:
        print(
            f"dualpix: warning: no {FIGURE_NAME}: {missing}",
            file=sys.stderr,
        )
    for line in _next_steps(paths[SCAN_NAME], solver, size, missing is None):
        print(line, file=text)
    return {
        "solver": solver,
        "pattern_family": plan.family,
        "patterns": result.patterns_used,
        "planned": plan.count,
        "psnr_db": round(quality, 3),
        "scan_seconds": round(summary.seconds, 3),
        "reconstruct_seconds": round(seconds, 3),
        "scan_file": str(paths[SCAN_NAME]),
        "figure": names.get(FIGURE_NAME),
        "files": [names[name] for name in written],
    }


def _next_steps(scan: Path, solver: str, size: tuple[int, int], figures: bool) -> list[str]:
    """What to run next: another solver on the same scan, then a scan of one's own."""
    other = "amp" if solver != "amp" and min(size) >= 16 else ("tv" if solver != "tv" else "romp")
    why = {
        "amp": "the best quality, about 10x tv's time",
        "tv": "the quick default",
        "romp": "the paper's ROMP in the Daubechies-8 basis",
    }[other]
    folder = scan.parent
    out = shlex.quote(str(folder / f"{other}.png"))
    command = f"dualpix reconstruct {shlex.quote(str(scan))} --solver {other} --out {out}"
    if figures:
        command += f" --figure {shlex.quote(str(folder / f'{other}-figure.png'))}"
    return [
        "next:",
        f"  {command}   # {why}",
        "  dualpix scan single-pixel --sensor 'sim://?scene=camera' --size 64 --ratio 0.4 "
        "--out scan.h5   # a scan of your own; with a board: docs/quickstart.md",
    ]
