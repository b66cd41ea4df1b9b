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
    floor = NoiseFloor(max_iterations)
    with ThreadPoolExecutor(max(1, min(threads, 2))) as pool:
        while floor.another():
            pseudo = x + scale * patterns.adjoint(z)
            sigma = float(np.linalg.norm(z) * scale)
            image = (pseudo + mean).reshape(image_shape)
            step = PROBE_STEP * float(np.abs(pseudo).max()) or 1.0
            probe = rng.standard_normal(n).astype(np.float32)
            denoised, moved = probed(pool, denoise, image, sigma, probe, step)
            if floor.reached(sigma, denoised):
                break
            divergence = float(probe @ (moved - denoised)) / step
            x = denoised - mean
            z = data - scale * patterns.forward(x) + z * np.float32(divergence / k)
    return floor.result(image_shape)


class NoiseFloor:
    """The iterations of a denoiser-based solver: the estimate whose denoiser input was least
    noisy so far, and whether that noise level has stopped falling (by IMPROVEMENT in PATIENCE
    iterations: the floor or a fixed point)."""

    def __init__(self, max_iterations: int) -> None:
        self.max_iterations = max_iterations
        self.iterations = 0
        self.sigma = np.inf
        self.estimate: np.ndarray | None = None
        self.stalled = 0
        self.stopped = "iterations"

    def another(self) -> bool:
        """Whether one more iteration may run (counted)."""
        self.iterations += 1
        return self.iterations <= self.max_iterations

    def reached(self, sigma: float, estimate: np.ndarray) -> bool:
        """Keep ``estimate`` if its input's noise ``sigma`` is the least yet; True to stop."""
        self.stalled = 0 if sigma < self.sigma * (1.0 - IMPROVEMENT) else self.stalled + 1
        if sigma < self.sigma:
            self.sigma, self.estimate = sigma, estimate
        if self.stalled >= PATIENCE:
            self.stopped = "converged"
        return self.stopped == "converged"

    def result(self, image_shape: tuple[int, int]) -> AMPResult:
        image = np.maximum(self.estimate, 0.0).reshape(image_shape).astype(np.float32)
        return AMPResult(image, min(self.iterations, self.max_iterations), self.sigma, self.stopped)


def probed(
    pool: ThreadPoolExecutor,
    denoise: Denoiser,
    image: np.ndarray,
    sigma: float,
    probe: np.ndarray,
    step: float,
) -> tuple[np.ndarray, np.ndarray]:
    """The denoised image and the denoised image moved by ``step`` along ``probe``, flat, the
    two calls at once on ``pool`` (their difference estimates the divergence)."""
    calls = [
        pool.submit(denoise, image, sigma),
        pool.submit(denoise, image + step * probe.reshape(image.shape), sigma),
    ]
    denoised, moved = (call.result().ravel() for call in calls)
    return denoised, moved
