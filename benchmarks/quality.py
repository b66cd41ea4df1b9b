"""Single-pixel quality: PSNR against sampling ratio for every pattern family and solver.

pylops is the peer. 128x128 images shipped in packages (scikit-image's camera, PyWavelets'
ascent and aero; with --images all, five more of scikit-image's), scans of every pattern family
(Bernoulli, lowest-sequency Hadamard, scrambled Hadamard, variable-density Hadamard) at 1-25 %,
noise-free and with Gaussian reading noise at a photodiode SNR of 60 dB (σ = flood reading /
1000). Every dualpix solver that applies to a family runs through the public API on the same
files (flood sums and dark readings included; `amp` runs as D-VAMP on scrambled rows of a
power-of-two grid); the oracle is the best k/5-term DB8 approximation of the true image.
pylops' FISTA in DB8 (with the same mean row, 300 iterations) runs on the noise-free camera
image's Bernoulli scans, its SplitBregman TV on that image at 10 % (both take tens of seconds a
case); OMP runs there at every ratio, elsewhere up to 25 %. Prints a table, writes a PNG plot,
then the best family against the best Bernoulli result, then one JSON line with every figure.

    pip install -e '.[bench]' && python benchmarks/quality.py [--images camera --ratios 0.1,0.4]
"""

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np
from sample_images import IMAGES, MORE_IMAGES, best_terms, package_image, write_scan

from dualpix.errors import DualpixError
from dualpix.io.acquisition_file import read_acquisition
from dualpix.reconstruction.metrics import psnr
from dualpix.reconstruction.operators import make_basis
from dualpix.reconstruction.single_pixel import (
    SOLVERS,
    SinglePixelSettings,
    reconstruct_single_pixel,
)

SIZE = 128
RATIOS = (0.01, 0.02, 0.05, 0.1, 0.25)
SNR_DB = 60.0
PYLOPS_FISTA_ITERATIONS = 300
FULL_CASE = ("camera", "off")
"""image and noise on which every slow method runs at every ratio"""
OMP_RATIO_LIMIT = 0.25
"""elsewhere OMP runs up to this ratio: above it, one case takes minutes (k/5 iterations)"""
PYLOPS_TV_CASE = ("camera", 0.1, "off")
SCANS = {
    "bernoulli": ("bernoulli", {}),
    "hadamard": ("hadamard", {"order": "sequency"}),
    "hadamard-cake": ("hadamard", {"order": "cake-cutting"}),
    "hadamard-scrambled": ("hadamard-scrambled", {}),
    "hadamard-vd": ("hadamard-vd", {}),
}
"""a scan's label: its pattern family and the family's options (hadamard-vd at its default
share; --vd-shares adds others as hadamard-vd0.75 ...)"""
TARGET_SOLVERS = ("tv", "amp")
"""the targets compare the default solver or amp on each side"""


def pylops_fista(signs: np.ndarray, y: np.ndarray, total: float, shape) -> np.ndarray:
    """pylops FISTA on the dense DB8 system [S Ψᵀ; 1ᵀΨᵀ] x̂ = [y; Σx], float32, its own step."""
    import pylops
    from pylops.optimization.sparsity import fista

    basis = make_basis("db8", shape)
    rows = np.vstack([signs, np.ones((1, signs.shape[1]))]).astype(np.float32)
    operator = pylops.MatrixMult(basis.analyze_rows(rows), dtype="float32")
    data = np.append(y, total).astype(np.float32)
    eps = 1e-4 * np.abs(operator.H @ data).max()
    coefficients = fista(operator, data, niter=PYLOPS_FISTA_ITERATIONS, eps=eps)[0]
    return basis.adjoint(coefficients).reshape(shape)


def pylops_tv(signs: np.ndarray, y: np.ndarray, total: float, shape) -> np.ndarray:
    """pylops SplitBregman with isotropic-style first derivatives (anisotropic TV)."""
    import pylops
    from pylops.optimization.sparsity import splitbregman

    rows = np.vstack([signs, np.ones((1, signs.shape[1]))])
    operator = pylops.MatrixMult(rows)
    derivatives = [
        pylops.FirstDerivative(shape, axis=axis, edge=False, kind="backward") for axis in (0, 1)
    ]
    image = splitbregman(
        operator,
        np.append(y, total),
        derivatives,
        niter_outer=20,
        niter_inner=5,
        mu=0.05,
        epsRL1s=[1.0, 1.0],
        tol=1e-4,
        tau=1.0,
        engine="scipy",
        **{"iter_lim": 10, "damp": 1e-4},
    )[0]
    return image.reshape(shape)


def run_case(image, name, ratio, noise, scan_label, solvers, workdir: Path, peers: bool = True):
    family, options = scan_options(scan_label)
    count = round(ratio * image.size)
    sigma = image.sum() / 10 ** (SNR_DB / 20) if noise == "on" else 0.0
    scan = workdir / f"{name}-{ratio}-{noise}-{scan_label}.h5"
    signs = write_scan(scan, image, count, noise=sigma, family=family, **options)
    acquisition = read_acquisition(scan)
    row: dict = {"image": name, "ratio": ratio, "noise": noise, "scan": scan_label}
    row["patterns"] = count
    row["oracle_psnr"] = psnr(best_terms(image, count // 5), image)
    for solver in solvers:
        if solver == "omp" and ratio > OMP_RATIO_LIMIT and (name, noise) != FULL_CASE:
            continue
        started = time.perf_counter()
        try:
            result = reconstruct_single_pixel(acquisition, SinglePixelSettings(solver))
        except DualpixError:
            continue  # a solver that does not apply to this family (amp on ordered rows ...)
        row[f"{solver}_seconds"] = time.perf_counter() - started
        row[f"{solver}_psnr"] = psnr(result.image, image)
    if family != "bernoulli" or not peers:
        return row
    y = acquisition.differential()
    total = float(np.mean(acquisition.positive + acquisition.negative))
    started = time.perf_counter()
    if (name, noise) == FULL_CASE:
        row["pylops_fista_psnr"] = psnr(pylops_fista(signs, y, total, image.shape), image)
        row["pylops_fista_seconds"] = time.perf_counter() - started
    if (name, ratio, noise) == PYLOPS_TV_CASE:
        started = time.perf_counter()
        row["pylops_tv_psnr"] = psnr(pylops_tv(signs, y, total, image.shape), image)
        row["pylops_tv_seconds"] = time.perf_counter() - started
    return row


def scan_options(label: str) -> tuple[str, dict]:
    """A scan label's family and options: the SCANS table, or hadamard-vd<share>."""
    if label in SCANS:
        return SCANS[label]
    return "hadamard-vd", {"share": float(label.removeprefix("hadamard-vd"))}


def best(row: dict, solvers) -> float | None:
    found = [row[f"{s}_psnr"] for s in solvers if f"{s}_psnr" in row]
    return max(found) if found else None


def against_bernoulli(rows: list[dict]) -> list[dict]:
    """Per image, noise and ratio: the best Hadamard scan with tv or amp against the best of
    tv and amp on Bernoulli rows."""
    cases = {}
    for row in rows:
        cases.setdefault((row["image"], row["noise"], row["ratio"]), []).append(row)
    found = []
    for (name, noise, ratio), chosen in cases.items():
        bernoulli = [r for r in chosen if r["scan"] == "bernoulli"]
        others = [(best(r, TARGET_SOLVERS), r["scan"]) for r in chosen if r["scan"] != "bernoulli"]
        others = [pair for pair in others if pair[0] is not None]
        if not bernoulli or not others:
            continue
        base = best(bernoulli[0], TARGET_SOLVERS)
        top, label = max(others)
        found.append(
            {
                "image": name,
                "noise": noise,
                "ratio": ratio,
                "bernoulli_db": base,
                "best_scan": label,
                "best_db": top,
                "gain_db": top - base,
            }
        )
    return found


def plot(rows: list[dict], solvers, path: Path) -> None:
    """One panel per image: a colour per scan (its best solver), solid noise-free, dashed noisy,
    and the oracle."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    images = list(dict.fromkeys(row["image"] for row in rows))
    scans = [*dict.fromkeys(row["scan"] for row in rows), "oracle"]
    colours = dict(zip(scans, plt.get_cmap("tab10").colors, strict=False))
    figure, axes = plt.subplots(1, len(images), figsize=(5 * len(images), 4), squeeze=False)
    for axis, name in zip(axes[0], images, strict=True):
        for noise, style in (("off", "-"), ("on", "--")):
            for scan in scans:
                if scan == "oracle":
                    chosen = [r for r in rows if r["image"] == name and r["noise"] == noise]
                    chosen = list({r["ratio"]: r for r in chosen}.values())
                    values = [r["oracle_psnr"] for r in chosen]
                    if noise == "on":
                        continue
                else:
                    chosen = [
                        r
                        for r in rows
                        if (r["image"], r["noise"], r["scan"]) == (name, noise, scan)
                        and best(r, solvers) is not None
                    ]
                    values = [best(r, solvers) for r in chosen]
                if not chosen:
                    continue
                label = scan if noise == "off" else f"{scan} ({SNR_DB:.0f} dB SNR)"
                axis.plot(
                    [100 * r["ratio"] for r in chosen],
                    values,
                    style,
                    color=colours[scan],
                    marker="o",
                    markersize=3,
                    label=label,
                )
        axis.set(title=f"{name} {SIZE}x{SIZE}", xlabel="patterns (% of pixels)", ylabel="PSNR dB")
        axis.set_xscale("log")
        axis.grid(alpha=0.3)
    axes[0][0].legend(fontsize=6)
    figure.tight_layout()
    figure.savefig(path, dpi=120)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--images", default=",".join(IMAGES), help=f"names; 'all' adds {', '.join(MORE_IMAGES)}"
    )
    parser.add_argument("--ratios", default=",".join(str(r) for r in RATIOS))
    parser.add_argument("--solvers", default=",".join(SOLVERS))
    parser.add_argument("--scans", default=",".join(SCANS), help="labels of SCANS")
    parser.add_argument("--vd-shares", default="", help="more hadamard-vd shares, e.g. 0.75,0.9")
    parser.add_argument("--no-peers", action="store_true", help="without pylops' FISTA and TV")
    parser.add_argument("--plot", type=Path, default=Path("quality.png"))
    args = parser.parse_args()
    solvers = args.solvers.split(",")
    scans = args.scans.split(",") + [f"hadamard-vd{s}" for s in args.vd_shares.split(",") if s]
    header = (
        f"{'image':>9} {'noise':>5} {'ratio':>5} {'scan':>18} | "
        + " | ".join(f"{c + ' dB':>10} {'s':>5}" for c in solvers)
        + f" | {'oracle dB':>9}"
    )
    print(header)
    print("-" * len(header))
    rows = []
    with tempfile.TemporaryDirectory() as workdir:
        names = [*IMAGES, *MORE_IMAGES] if args.images == "all" else args.images.split(",")
        for name in names:
            image = package_image(name, SIZE)
            for noise in ("off", "on"):
                for ratio in (float(r) for r in args.ratios.split(",")):
                    for scan in scans:
                        row = run_case(
                            image,
                            name,
                            ratio,
                            noise,
                            scan,
                            solvers,
                            Path(workdir),
                            not args.no_peers,
                        )
                        rows.append(row)
                        print_row(row, solvers)
    plot(rows, solvers, args.plot)
    print(f"plot: {args.plot}")
    comparison = against_bernoulli(rows)
    for case in comparison:
        print(
            f"{case['image']:>9} {case['noise']:>5} {case['ratio']:>5.2f}: best Hadamard "
            f"{case['best_scan']} {case['best_db']:.2f} dB, Bernoulli {case['bernoulli_db']:.2f}"
            f" dB ({case['gain_db']:+.2f})"
        )
    summary = summarise(comparison)
    for key, value in summary.items():
        print(f"{key}: {value}")
    rounded = [
        {k: round(v, 3) if isinstance(v, float) else v for k, v in row.items()} for row in rows
    ]
    print(
        json.dumps(
            {"benchmark": "quality", "size": SIZE, "snr_db": SNR_DB, **summary, "rows": rounded}
        )
    )


def print_row(row: dict, solvers) -> None:
    cells = " | ".join(
        f"{row[f'{c}_psnr']:>10.2f} {row[f'{c}_seconds']:>5.1f}"
        if f"{c}_psnr" in row
        else f"{'-':>10} {'-':>5}"
        for c in solvers
    )
    print(
        f"{row['image']:>9} {row['noise']:>5} {row['ratio']:>5.2f} {row['scan']:>18} | {cells} | "
        f"{row['oracle_psnr']:>9.2f}",
        flush=True,
    )
    for peer in ("pylops_fista", "pylops_tv"):
        if f"{peer}_psnr" in row:
            print(f"{'':>21}{peer}: {row[f'{peer}_psnr']:.2f} dB in {row[f'{peer}_seconds']:.1f} s")


def summarise(comparison: list[dict]) -> dict:
    """The issue's targets: camera noise-free, the mean gain on the other images noise-free,
    the worst gain with noise, per ratio."""
    summary: dict = {}
    for ratio in sorted({case["ratio"] for case in comparison}):
        at = [case for case in comparison if case["ratio"] == ratio]
        camera = [c for c in at if (c["image"], c["noise"]) == ("camera", "off")]
        others = [c["gain_db"] for c in at if c["image"] != "camera" and c["noise"] == "off"]
        noisy = [c["gain_db"] for c in at if c["noise"] == "on"]
        key = f"{100 * ratio:g}pct"
        if camera:
            summary[f"camera_best_hadamard_db_{key}"] = round(camera[0]["best_db"], 2)
        if others:
            summary[f"other_images_mean_gain_db_{key}"] = round(float(np.mean(others)), 2)
        if noisy:
            summary[f"noisy_worst_gain_db_{key}"] = round(min(noisy), 2)
    return summary


if __name__ == "__main__":
    main()
