"""Single-pixel reconstruction of Hadamard-family scans: the fast operator behind every solver."""

from pathlib import Path

import numpy as np
import pytest

from dualpix.errors import DualpixError
from dualpix.io.acquisition_file import Acquisition, read_acquisition
from dualpix.io.acquisition_writer import AcquisitionWriter
from dualpix.patterns import PatternSet, halves
from dualpix.reconstruction.metrics import psnr
from dualpix.reconstruction.single_pixel import SinglePixelSettings, reconstruct_single_pixel
from dualpix_sim.scenes import fit_to_region, load_scene


def scene(size: int = 64) -> np.ndarray:
    """The simulator's ascent image (texture and edges) on a size x size grid."""
    return fit_to_region(load_scene("ascent"), size, size).astype(np.float64)


def cartoon(size: int = 64) -> np.ndarray:
    """Flat shapes on smooth shading: what TV restores beyond the measured low sequencies."""
    y, x = np.mgrid[:size, :size] / size
    image = 0.2 + 0.3 * x * y
    image[size // 8 : size // 2, size // 8 : size // 3] = 0.9
    image[size // 2 : 7 * size // 8, size // 2 : 7 * size // 8] = 0.5
    return image


def texture(size: int = 64) -> np.ndarray:
    """Stripes on a ramp, and a patch of finer stripes: repeating structure TV smears."""
    y, x = np.mgrid[:size, :size] / size
    image = 0.3 + 0.3 * x + 0.2 * (np.sin(2 * np.pi * 6 * (x + 0.5 * y)) > 0)
    image[8:24, 28:44] = 0.9 - 0.3 * (np.cos(2 * np.pi * 8 * y[8:24, 28:44]) > 0)
    return image


def scan(
    path: Path, image: np.ndarray, patterns: PatternSet, stored_seed: int | None = None
) -> Acquisition:
    """A noise-free scan file of ``image``, read back; with ``stored_seed`` the file's
    attributes name another seed than the one that made its rows (the rows are the truth)."""
    x = image.ravel()
    attrs = None if stored_seed is None else {"seed": stored_seed}
    with AcquisitionWriter(
        path, "single-pixel", image.shape, patterns.seed, patterns, attrs=attrs
    ) as writer:
        writer.write_dataset("dark", np.float32(0.0))
        for row in patterns.signs():
            up, down = halves(row, image.shape)
            writer.append(np.float32(up.ravel() @ x), np.float32(down.ravel() @ x))
    return read_acquisition(path)


def solve(acquisition: Acquisition, solver: str, **settings) -> np.ndarray:
    return reconstruct_single_pixel(acquisition, SinglePixelSettings(solver, **settings)).image


def test_the_linear_inverse_is_exact_with_every_row(tmp_path):
    truth = scene(16)
    acquisition = scan(
        tmp_path / "scan.h5", truth, PatternSet("hadamard", truth.shape, truth.size - 1)
    )
    np.testing.assert_allclose(solve(acquisition, "linear"), truth, atol=1e-5)


@pytest.mark.parametrize("order", ["sequency", "cake-cutting"])
def test_tv_on_the_lowest_rows_beats_their_linear_inverse(tmp_path, order):
    truth = cartoon()
    acquisition = scan(
        tmp_path / "scan.h5", truth, PatternSet("hadamard", truth.shape, 410, order=order)
    )
    linear, tv = (psnr(solve(acquisition, name), truth) for name in ("linear", "tv"))
    assert linear > 19.0 and tv > linear + 2.0


def test_amp_on_scrambled_rows_recovers_what_tv_smears(tmp_path):
    truth = texture()
    acquisition = scan(
        tmp_path / "scan.h5", truth, PatternSet("hadamard-scrambled", truth.shape, 820, seed=4)
    )
    amp, tv = (psnr(solve(acquisition, name), truth) for name in ("amp", "tv"))
    assert amp > 26.0 and amp > tv + 3.0


@pytest.mark.parametrize(("solver", "agreement"), [("tv", 45.0), ("fista", 35.0), ("omp", 100.0)])
def test_the_fast_operator_gives_what_the_stored_rows_give(tmp_path, solver, agreement):
    """Rows another tool stored (their attributes name another seed) are used as stored, a
    dense matrix; the same rows through the transform give the same image (to the PSNR
    ``agreement``: TV and FISTA step by different norm bounds on the two paths, OMP has no
    step)."""
    truth = scene(32)
    patterns = PatternSet("hadamard-scrambled", truth.shape, 300, seed=2)
    fast_scan = scan(tmp_path / "fast.h5", truth, patterns)
    stored_scan = scan(tmp_path / "stored.h5", truth, patterns, stored_seed=9)
    assert fast_scan.fast_patterns is not None and stored_scan.fast_patterns is None
    fast, stored = solve(fast_scan, solver), solve(stored_scan, solver)
    assert psnr(fast, truth) > 16.0
    assert psnr(fast, stored) > agreement


def test_amp_is_refused_on_ordered_rows_and_linear_on_bernoulli_rows(tmp_path):
    truth = scene()
    with pytest.raises(DualpixError, match=r"random-like rows.*use --solver tv"):
        solve(
            scan(
                tmp_path / "scan.h5", truth, PatternSet("hadamard-vd", truth.shape, 300, share=0.5)
            ),
            "amp",
        )
    with pytest.raises(DualpixError, match="--solver linear needs the rows of a Hadamard"):
        solve(
            scan(tmp_path / "b.h5", truth, PatternSet("bernoulli", truth.shape, 300, seed=1)),
            "linear",
        )


def test_linear_takes_no_iteration_settings():
    with pytest.raises(DualpixError, match="do not apply to --solver linear"):
        SinglePixelSettings("linear", max_iterations=5)


def test_scrambled_rows_on_a_grid_that_is_not_a_power_of_two(tmp_path):
    """The grid embedded in the next H_N: rows not orthogonal, the norm bound √N still holds."""
    truth = scene(48)
    acquisition = scan(
        tmp_path / "scan.h5", truth, PatternSet("hadamard-scrambled", truth.shape, 700, seed=5)
    )
    assert psnr(solve(acquisition, "tv"), truth) > 22.0
    with pytest.raises(DualpixError, match="power-of-two grid"):
        solve(acquisition, "linear")
