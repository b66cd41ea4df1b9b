"""Denoising approximate message passing (D-AMP): compressive sensing with an image denoiser.

For i.i.d. ±1 patterns, AMP's corrected residual makes each pseudo-image x + Aᵀz the true
image plus white Gaussian noise of a known level (Donoho, Maleki and Montanari 2009), so the
best image model is whatever the best denoiser knows (Metzler, Maleki and Baraniuk, "From
denoising to compressed sensing", 2016). With the collaborative filter of
``solvers.collaborative`` it recovers textured images that TV and wavelet sparsity smear.

The zero-mean ±1 rows hardly see the image's mean, so the measured sum fixes it: AMP runs on
x − mean. The Onsager term needs the denoiser's divergence, estimated by one random probe
(Ramani, Blu and Unser 2008) with a step of 1/100 of the pseudo-image's range: smaller steps
make the estimate jump with the denoiser's hard thresholds.
"""

from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from dualpix.reconstruction.operators import LinearOperator
from dualpix.reconstruction.solvers.collaborative import collaborative_filter

MAX_ITERATIONS = 15
"""a cap: it usually stops earlier, at its noise floor (measured: docs/performance.md,
'Design measurements')"""
PROBE_STEP = 1e-2
"""divergence probe step, relative to the largest pseudo-image value"""
PATIENCE = 3
"""stop after this many iterations without the noise level falling by IMPROVEMENT"""
IMPROVEMENT = 0.01

Denoiser = Callable[[np.ndarray, float], np.ndarray]


@dataclass(frozen=True)
class AMPResult:
    image: np.ndarray
    """(h, w) float32, non-negative"""
    iterations: int
    """iterations run (the estimate returned may be an earlier one)"""
    noise: float
    """the pseudo-image's noise σ at the returned estimate, in image units"""
    stopped: str


def denoising_amp(
    patterns: LinearOperator,
    measurements: np.ndarray,
    image_shape: tuple[int, int],
    total: float,
    max_iterations: int = MAX_ITERATIONS,
    denoise: Denoiser = collaborative_filter,
    seed: int = 0,
    threads: int = 1,
) -> AMPResult:
    """The image x (``image_shape``) with S x = ``measurements`` (k,) and Σx = ``total``, S
    given by ``patterns`` (random-like rows: Bernoulli or scrambled Hadamard).

    Returns the estimate whose pseudo-image was least noisy; stops once that noise level has
    not fallen by 1 % in ``PATIENCE`` iterations (the noise floor or a fixed point). With 2
    ``threads`` the probed and unprobed denoiser calls run at once (the same result).
    """
    k, n = patterns.shape
    scale = np.float32(1.0 / np.sqrt(k))  # A = S / √k has unit columns
    mean = np.float32(total / n)
    row_sums = patterns.forward(np.ones(n, np.float32))  # integers: exact in any order
    data = scale * (np.asarray(measurements, np.float32) - mean * row_sums)
    rng = np.random.default_rng(seed)
    x = np.zeros(n, np.float32)
    z = data.copy()
    best = (np.inf, x)
    stalled = 0
    stopped = "iterations"
    iterations = 0
    with ThreadPoolExecutor(max(1, min(threads, 2))) as pool:
        while iterations < max_iterations:
            iterations += 1
            pseudo = x + scale * patterns.adjoint(z)
            sigma = float(np.linalg.norm(z) * scale)
            image = (pseudo + mean).reshape(image_shape)
            step = PROBE_STEP * float(np.abs(pseudo).max()) or 1.0
            probe = rng.standard_normal(n).astype(np.float32)
            calls = [
                pool.submit(denoise, image, sigma),
                pool.submit(denoise, image + step * probe.reshape(image_shape), sigma),
            ]
            denoised, moved = (call.result().ravel() for call in calls)
            stalled = 0 if sigma < best[0] * (1.0 - IMPROVEMENT) else stalled + 1
            if sigma < best[0]:
                best = (sigma, denoised)
            if stalled >= PATIENCE:
                stopped = "converged"
                break
            divergence = float(probe @ (moved - denoised)) / step
            x = denoised - mean
            z = data - scale * patterns.forward(x) + z * np.float32(divergence / k)
    sigma, denoised = best
    image = np.maximum(denoised, 0.0).reshape(image_shape).astype(np.float32)
    return AMPResult(image, iterations, sigma, stopped)
