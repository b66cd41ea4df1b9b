"""Total-variation reconstruction: the image with the least edge content that fits the scan.

Natural images are piecewise smooth, so among all images agreeing with the measurements the
one of minimal total variation is a far better guess than any k-term wavelet fit (this is
TVAL3's model, the Rice single-pixel camera's solver). Solved by the primal-dual method of
Chambolle and Pock, over-relaxed, on

    min_x  TV(x)   subject to   ||S x_c − y_c|| <= radius_c,   x >= 0,   Σ x_c = mean_c

for every channel c. The measured flood sum fixes the mean the ±1 rows cannot see; light is
never negative. The channels share one vectorial TV, so a colour image keeps its edges aligned.
Each iteration costs one product with S and one with Sᵀ, through the pattern family's
operator (a dense matrix for Bernoulli rows, fast transforms for Hadamard rows).
"""

from dataclasses import dataclass

import numpy as np

from dualpix.reconstruction.operators import LinearOperator

STEP_RATIO = 0.07
"""primal over dual step (times ||K||): the fastest to converge (measured: docs/performance.md,
'Design measurements')"""
RELAXATION = 1.8
"""over-relaxation of each primal-dual step (in (0, 2)): fewer iterations than plain CP
(measured: docs/performance.md, 'Design measurements')"""


@dataclass(frozen=True)
class TVResult:
    image: np.ndarray
    """(h, w, channels), float32"""
    iterations: int
    change: float
    """relative change of the image in the last iteration"""
    stopped: str


def total_variation(
    patterns: LinearOperator,
    measurements: np.ndarray,
    image_shape: tuple[int, int],
    norm: float,
    mean: np.ndarray | None = None,
    radius: np.ndarray | None = None,
    max_iterations: int = 300,
    tol: float = 1e-3,
) -> TVResult:
    """Solve the problem above for ``measurements`` (k, channels) taken with ``patterns`` (S,
    k x n, float32 products; ``norm`` at least ||S||, ``solvers.steps``).

    ``mean`` is Σx per channel (None: unconstrained); ``radius`` is the allowed residual norm
    per channel (None: fit exactly). Stops when an iteration changes the image by less than
    ``tol`` relative to its norm.
    """
    y = np.asarray(measurements, dtype=np.float32).reshape(patterns.shape[0], -1)
    channels = y.shape[1]
    h, w = image_shape
    radius = np.zeros(channels) if radius is None else np.asarray(radius, float).reshape(-1)
    scale = np.float32(np.sqrt(8.0) / norm)
    tau = np.float32(STEP_RATIO / 4.0)
    sigma = np.float32(1.0 / (4.0 * STEP_RATIO))
    target = scale * y
    x = _feasible((np.zeros((h * w, channels), np.float32)), mean)
    dual_data = np.zeros_like(y)
    dual_grad = np.zeros((2, h, w, channels), np.float32)
    change, stopped = np.inf, "iterations"
    iteration = 0
    while iteration < max_iterations:
        iteration += 1
        image = x.reshape(h, w, channels)
        data_step = dual_data + sigma * (scale * patterns.forward(x))
        new_data = data_step - sigma * _project_balls(data_step / sigma, target, scale * radius)
        new_grad = _unit_ball(dual_grad + sigma * _gradient(image))
        extrapolated_data = 2.0 * new_data - dual_data
        extrapolated_grad = 2.0 * new_grad - dual_grad
        descent = scale * patterns.adjoint(extrapolated_data) + _gradient_adjoint(
            extrapolated_grad
        ).reshape(h * w, channels)
        new_x = _feasible(x - tau * descent, mean)
        step = new_x - x
        x += RELAXATION * step
        dual_data += RELAXATION * (new_data - dual_data)
        dual_grad += RELAXATION * (new_grad - dual_grad)
        change = float(np.linalg.norm(step) / max(np.linalg.norm(x), 1e-30))
        if change < tol:
            stopped = "converged"
            break
    image = np.maximum(x, 0.0).reshape(h, w, channels)
    return TVResult(image.astype(np.float32), iteration, change, stopped)


def _gradient(image: np.ndarray) -> np.ndarray:
    """Forward differences down and across, zero at the far edges: (2, h, w, channels)."""
    out = np.zeros((2, *image.shape), image.dtype)
    out[0, :-1] = image[1:] - image[:-1]
    out[1, :, :-1] = image[:, 1:] - image[:, :-1]
    return out


def _gradient_adjoint(field: np.ndarray) -> np.ndarray:
    """Dᵀ p for the forward differences above (minus the discrete divergence)."""
    down, across = field[0], field[1]
    out = np.zeros(down.shape, down.dtype)
    out[:-1] -= down[:-1]
    out[1:] += down[:-1]
    out[:, :-1] -= across[:, :-1]
    out[:, 1:] += across[:, :-1]
    return out


def _unit_ball(field: np.ndarray) -> np.ndarray:
    """Project each pixel's gradient (both directions, all channels) into the unit ball."""
    norms = np.sqrt(np.sum(field * field, axis=(0, 3), keepdims=True))
    return field / np.maximum(norms, 1.0)


def _project_balls(values: np.ndarray, centres: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """Each column of ``values`` moved into the ball of its radius around its centre."""
    offset = values - centres
    lengths = np.linalg.norm(offset, axis=0)
    shrink = np.where(lengths > radii, radii / np.maximum(lengths, 1e-30), 1.0)
    return centres + offset * shrink.astype(np.float32)


def _feasible(x: np.ndarray, mean: np.ndarray | None) -> np.ndarray:
    """Nearest image that is non-negative and, when given, sums to ``mean`` per channel."""
    if mean is None:
        return np.maximum(x, 0.0)
    return np.stack(
        [_simplex(x[:, c], float(total)) for c, total in enumerate(np.ravel(mean))], axis=1
    )


def _simplex(v: np.ndarray, total: float) -> np.ndarray:
    """Projection onto {u >= 0, Σu = total} (sort-based, Held et al. / Duchi et al.)."""
    if total <= 0.0:
        return np.zeros_like(v)
    ordered = np.sort(v)[::-1]
    excess = np.cumsum(ordered, dtype=np.float64) - total
    positive = ordered - excess / np.arange(1, len(v) + 1) > 0
    count = int(np.flatnonzero(positive)[-1]) + 1
    threshold = excess[count - 1] / count
    return np.maximum(v - np.float32(threshold), 0.0)
