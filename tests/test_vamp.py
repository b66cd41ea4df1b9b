"""D-VAMP on scrambled Hadamard rows: better than AMP where AMP's i.i.d. model is wrong."""

import numpy as np
import pytest
from test_single_pixel_families import scan, solve, texture

from dualpix.patterns import PatternSet
from dualpix.reconstruction.metrics import psnr
from dualpix.reconstruction.operators import HadamardOperator
from dualpix.reconstruction.solvers.amp import denoising_amp
from dualpix.reconstruction.solvers.vamp import denoising_vamp

SIZE = 32


def scrambled(count: int) -> HadamardOperator:
    return HadamardOperator.of(PatternSet("hadamard-scrambled", (SIZE, SIZE), count, seed=3))


@pytest.mark.parametrize(("noisy", "margin"), [(False, 1.0), (True, 2.0)])
def test_vamp_beats_amp_on_orthogonal_rows(noisy, margin):
    """Measured at 25 % on this 32x32 texture: +1.6 dB noise-free, +3.0 dB at 60 dB SNR."""
    truth = texture(SIZE)
    patterns = scrambled(round(0.25 * truth.size))
    y = patterns.forward(truth.ravel())
    sigma = truth.sum() / 1000 * np.sqrt(2) if noisy else 0.0
    y = y + np.random.default_rng(5).normal(0.0, sigma, len(y))
    amp = denoising_amp(patterns, y, truth.shape, truth.sum())
    vamp = denoising_vamp(patterns, y, truth.shape, truth.sum(), sigma)
    assert psnr(vamp.image, truth) > psnr(amp.image, truth) + margin
    assert vamp.image.dtype == np.float32 and vamp.image.min() >= 0.0


def test_vamp_gives_the_same_bits_on_one_thread_or_two():
    truth = texture(SIZE)
    patterns = scrambled(200)
    y = patterns.forward(truth.ravel())
    one, two = (
        denoising_vamp(patterns, y, truth.shape, truth.sum(), threads=t).image for t in (1, 2)
    )
    np.testing.assert_array_equal(one, two)


def test_amp_runs_as_vamp_on_a_scrambled_scan_of_a_power_of_two_grid(tmp_path):
    """Through the file and the public solver choice: AMP alone gives 26.4 dB here."""
    truth = texture(SIZE)
    acquisition = scan(
        tmp_path / "scan.h5", truth, PatternSet("hadamard-scrambled", truth.shape, 256, seed=3)
    )
    assert psnr(solve(acquisition, "amp"), truth) > 27.5
