"""Single-pixel reconstruction of Hadamard-family scans: the fast operator behind every solver."""

from pathlib import Path

import numpy as np
import pytest

from dualpix.errors import DualpixError
from dualpix.io.acquisition_file import Acquisition
from dualpix.patterns import PatternSet, pack_signs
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


def scan(image: np.ndarray, patterns: PatternSet, stored_seed: int | None = None) -> Acquisition:
    """A noise-free scan of ``image`` as the reader returns it; with ``stored_seed`` the
    file's attributes name another seed than the one that made its rows (another tool's file)."""
    signs = patterns.signs().astype(np.float64)
    x = image.ravel()
    y, flood = signs @ x, x.sum()
    attrs = patterns.attributes()
    if stored_seed is not None:
        attrs["seed"] = stored_seed
    return Acquisition(
        path=Path("scan.h5"),
        mode="single-pixel",
        pattern_shape=image.shape,
        seed=attrs["seed"],
        count=patterns.count,
        completed=patterns.count,
        patterns=pack_signs(patterns.signs()),
        positive=((flood + y) / 2).astype(np.float32),
        negative=((flood - y) / 2).astype(np.float32),
        dark=np.float32(0.0),
        attrs=attrs,
    )


def solve(acquisition: Acquisition, solver: str, **settings) -> np.ndarray:
    return reconstruct_single_pixel(acquisition, SinglePixelSettings(solver, **settings)).image


def test_the_linear_inverse_is_exact_with_every_row():
    truth = scene(16)
    acquisition = scan(truth, PatternSet("hadamard", truth.shape, truth.size - 1))
    np.testing.assert_allclose(solve(acquisition, "linear"), truth, atol=1e-5)


@pytest.mark.parametrize("order", ["sequency", "cake-cutting"])
def test_tv_on_the_lowest_rows_beats_their_linear_inverse(order):
    truth = cartoon()
    acquisition = scan(truth, PatternSet("hadamard", truth.shape, 410, order=order))
    linear, tv = (psnr(solve(acquisition, name), truth) for name in ("linear", "tv"))
    assert linear > 19.0 and tv > linear + 2.0


def test_amp_on_scrambled_rows_recovers_what_tv_smears():
    truth = texture()
    acquisition = scan(truth, PatternSet("hadamard-scrambled", truth.shape, 820, seed=4))
    amp, tv = (psnr(solve(acquisition, name), truth) for name in ("amp", "tv"))
    assert amp > 26.0 and amp > tv + 3.0


@pytest.mark.parametrize(("solver", "agreement"), [("tv", 45.0), ("fista", 35.0), ("omp", 100.0)])
def test_the_fast_operator_gives_what_the_stored_rows_give(solver, agreement):
    """Rows another tool stored (their attributes name another seed) are used as stored, a
    dense matrix; the same rows through the transform give the same image (to the PSNR
    ``agreement``: TV and FISTA step by different norm bounds on the two paths, OMP has no
    step)."""
    truth = scene(32)
    patterns = PatternSet("hadamard-scrambled", truth.shape, 300, seed=2)
    fast = solve(scan(truth, patterns), solver)
    stored = solve(scan(truth, patterns, stored_seed=9), solver)
    assert psnr(fast, truth) > 16.0
    assert psnr(fast, stored) > agreement


def test_amp_is_refused_on_ordered_rows_and_linear_on_bernoulli_rows():
    truth = scene()
    with pytest.raises(DualpixError, match=r"random-like rows.*use --solver tv"):
        solve(scan(truth, PatternSet("hadamard-vd", truth.shape, 300, share=0.5)), "amp")
    with pytest.raises(DualpixError, match="--solver linear needs the rows of a Hadamard"):
        solve(scan(truth, PatternSet("bernoulli", truth.shape, 300, seed=1)), "linear")


def test_linear_takes_no_iteration_settings():
    with pytest.raises(DualpixError, match="do not apply to --solver linear"):
        SinglePixelSettings("linear", max_iterations=5)


def test_scrambled_rows_on_a_grid_that_is_not_a_power_of_two():
    """The grid embedded in the next H_N: rows not orthogonal, the norm bound √N still holds."""
    truth = scene(48)
    acquisition = scan(truth, PatternSet("hadamard-scrambled", truth.shape, 700, seed=5))
    assert psnr(solve(acquisition, "tv"), truth) > 22.0
    with pytest.raises(DualpixError, match="power-of-two grid"):
        solve(acquisition, "linear")
