"""Denoising vector AMP (D-VAMP) for orthogonal rows: AMP's counterpart for scrambled Hadamard.

AMP's Onsager term is derived for i.i.d. rows. Rows of a Hadamard matrix under a random
permutation of cells are orthogonal instead (S Sᵀ = n I), and there AMP's pseudo-image is not
the image plus white noise of the level it assumes (measured: 2-3 dB below AMP on Bernoulli
rows at 25 %; D-VAMP on them is level with it). VAMP (Rangan, Schniter and Fletcher 2019;
with a denoiser, Schniter, Rangan and Fletcher 2016; OAMP, Ma and Ping 2017) alternates two
estimators that each pass on only their *extrinsic* part, which for right-rotationally
invariant rows is the image plus white noise of a level that can be tracked. With orthonormal
rows A = S/√n the linear (LMMSE) half is closed form: whatever the noise, its extrinsic image
is r + Aᵀ(y − A r)/δ (δ = k/n), its error variance ((1 − δ) q + δ σ_w²)/δ where
q = ||y − A r||²/k; the denoiser half subtracts its own divergence α (one random probe) and
rescales by 1/(1 − α).

The image's mean is fixed by the measured sum, outside the iteration: the denoiser keeps the
mean exactly (divergence 1 along it, not α), so with the all-ones row as one more orthogonal
row the mean's error would grow by 1 − 1/δ each pass (measured: diverged within three).
"""

from concurrent.futures import ThreadPoolExecutor

import numpy as np

from dualpix.reconstruction.operators import LinearOperator
from dualpix.reconstruction.solvers.amp import (
    MAX_ITERATIONS,
    AMPResult,
    Denoiser,
    NoiseFloor,
    probed,
)
from dualpix.reconstruction.solvers.collaborative import collaborative_filter

PROBE_STEP = 0.1
"""divergence probe step, relative to the denoiser input's noise σ (0.02-0.3 measured within
0.2 dB of each other: docs/performance.md)"""
LARGEST_DIVERGENCE = 0.99
"""α is kept below 1, where the extrinsic image 1/(1 − α) is undefined"""


def denoising_vamp(
    patterns: LinearOperator,
    measurements: np.ndarray,
    image_shape: tuple[int, int],
    total: float,
    noise: float = 0.0,
    max_iterations: int = MAX_ITERATIONS,
    denoise: Denoiser = collaborative_filter,
    seed: int = 0,
    threads: int = 1,
) -> AMPResult:
    """The image x (``image_shape``) with S x = ``measurements`` (k,) + noise of σ ``noise``
    and Σx = ``total``, for rows of an n x n Hadamard matrix other than the all-ones one under
    a random permutation of cells (S Sᵀ = n I, S 1 = 0).

    Returns the denoised estimate whose input was least noisy; stops as ``denoising_amp``
    does. With 2 ``threads`` the probed and unprobed denoiser calls run at once (the same
    result).
    """
    k, n = patterns.shape
    delta = k / n
    scale = 1.0 / np.sqrt(n)  # A = S / √n has orthonormal rows
    mean = total / n
    row_sums = patterns.forward(np.ones(n, np.float64))
    data = scale * (np.asarray(measurements, np.float64) - mean * row_sums)
    noise_variance = float(noise) ** 2 / n  # of A x's entries
    rng = np.random.default_rng(seed)
    extrinsic = np.zeros(n)  # the denoiser's extrinsic image less the mean
    floor = NoiseFloor(max_iterations)
    with ThreadPoolExecutor(max(1, min(threads, 2))) as pool:
        while floor.another():
            residual = data - scale * patterns.forward(extrinsic)
            misfit = float(residual @ residual) / k
            sigma = float(np.sqrt(((1.0 - delta) * misfit + delta * noise_variance) / delta))
            pseudo = extrinsic + scale * patterns.adjoint(residual) / delta
            image = (pseudo + mean).reshape(image_shape).astype(np.float32)
            step = np.float32(PROBE_STEP * sigma or 1.0)
            probe = rng.standard_normal(n).astype(np.float32)
            found = probed(pool, denoise, image, sigma, probe, step)
            denoised, moved = (part.astype(np.float64) for part in found)
            if floor.reached(sigma, denoised):
                break
            divergence = float(probe @ (moved - denoised)) / (float(step) * n)
            divergence = min(max(divergence, 0.0), LARGEST_DIVERGENCE)
            extrinsic = (denoised - mean - divergence * pseudo) / (1.0 - divergence)
            extrinsic -= extrinsic.mean()  # the mean is known: only its error would grow
    return floor.result(image_shape)
