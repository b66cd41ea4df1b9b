"""The global part of a light transport: light that reaches a camera pixel from many cells.

Interreflection, light scattered under a surface and a bounce off a wall give every camera
pixel a little light from many projector cells: a dense, smooth part of its reflectance
function that no pursuit of a few hundred cells holds (the paper's Eq. 8 assumes it away). So
each row is modelled as t = s + Wᵀ g: s sparse in the pixel's basis (its direct light, as
before) and g the weights of m smooth coarse functions W, bilinear tents on a coarse grid of
nodes. The tents are a partition of unity, so together they hold the flood and any light that
varies slowly over the pattern grid; light spread a few cells around a pixel's direct light
is held by the cells themselves, once the slow part no longer hides them.

The ±1 patterns hardly see a row's mean, but every pattern pair sees it exactly: y₊ + y₋ is
the flood-lit value T 1 (less twice the dark level) whatever the pattern. Its mean over the k
pairs is one more measurement row, 1ᵀ t = f, with noise σ/√k, so it is weighted √k to share
the noise level σ of the ±1 rows.

A pixel (:func:`fit_global`) keeps its sparse result if that already fits its measurements
and its flood-lit value to the noise (so direct-only pixels cost nothing more). Otherwise the
sparse result's residual gives a first g. Where the sparse support cannot be trusted to hold
the direct cells (its pursuit ran out of budget, or it explains little: :func:`_trusted`), a
second pursuit, on the measurements less that light, finds the direct support the slow light
no longer disguises (its screening products derived from the first's, not made again);
support and tents are then fitted jointly by least squares, and the joint model is kept
where it lowers the residual by more than its extra unknowns are expected to (Akaike's
criterion with the scan's own noise level). Last, the weights are shared out among
neighbouring pixels (:func:`shared_weights`): global light is of low rank across a patch of
the image, so what many pixels see is kept and each pixel's own noise dropped.
"""

import os
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse

from dualpix.errors import DualpixError
from dualpix.reconstruction.operators import HadamardOperator
from dualpix.reconstruction.solvers.batched import STOP_REASONS, row_norms
from dualpix.reconstruction.transport.block_solver import (
    BATCH,
    RESIDUAL_FLOOR,
    TOLERANCE,
    BlockSolution,
    predicted_flood,
    replace_rows,
    select_rows,
)

MAX_NODES = 14
"""tent nodes per side of the pattern grid at most (196 tents, from 980 patterns on): the joint
fit's cost grows with the tents' count; at 1000 patterns 14 x 14 relit the corner's structured
patterns with half the error of 9 x 9, for 4-11 % more CPU (measured: docs/performance.md,
'Global light')"""
PATTERNS_PER_FUNCTION = 5
"""fewer nodes where a scan has fewer than this many patterns per coarse function"""
FLOOD_FLOOR = 1e-4
"""a flood-lit value predicted within this share counts as fitted, whatever the noise"""
RIDGE = 1e-10
"""added to the normal equations' diagonal, relative to its mean: keeps them solvable"""
SIGMA_FLOOR = 1e-6
"""noise levels below this share of the largest are taken as this (whitening divides by σ)"""
SEEN_ROWS = 64
"""patterns widened to float64 at a time to see the tents (not a float64 copy of all k x n)"""
UNEXPLAINED = 0.2
"""a sparse result whose held-back error exceeds this share of its held-back rows' norm is
pursued again (:func:`_trusted`; measured: docs/performance.md, 'Global light')"""
_BUDGET, _ITERATIONS = STOP_REASONS.index("budget"), STOP_REASONS.index("iterations")
TILE = 16
"""camera pixels per side of the tiles whose pixels share their tent weights
(:func:`shared_weights`; measured: docs/performance.md, 'Global light')"""
FIT_SIGMAS = 3.0
"""a sparse result fits when its residual is within this many standard deviations of pure
noise's (k σ², a χ² of k degrees of freedom) and it misses the flood-lit value by less than
this many σ/√k"""


@dataclass(frozen=True)
class GlobalModel:
    """What every block shares: the tents W (m, n) and what the patterns see of them."""

    functions: np.ndarray
    """W: (m, n) float32, each row a tent over the pattern grid (row-major)"""
    seen: np.ndarray
    """(k + 1, m) float64: row 0 the flood row √k W 1, then A Wᵀ"""


def node_count(side: int, patterns: int) -> int:
    """Tent nodes along one side of ``side`` cells for a scan of ``patterns`` patterns."""
    nodes = int(np.sqrt(patterns / PATTERNS_PER_FUNCTION))
    return max(1, min(MAX_NODES, nodes, side))


def tents(shape: tuple[int, int], nodes: tuple[int, int]) -> np.ndarray:
    """Bilinear tents on a ``nodes`` grid spanning ``shape``'s cell centres, (m, n) float32.

    The first and last node of each side sit on the first and last cell centre, so every cell
    is between nodes and the tents sum to 1 on every cell (a partition of unity).
    """

    def one_side(length: int, count: int) -> np.ndarray:
        if count == 1:
            return np.ones((1, length))
        centres = np.arange(length, dtype=np.float64)
        where = np.linspace(0.0, length - 1.0, count)
        step = where[1] - where[0]
        return np.maximum(0.0, 1.0 - np.abs(centres[None, :] - where[:, None]) / step)

    rows, columns = one_side(shape[0], nodes[0]), one_side(shape[1], nodes[1])
    functions = np.einsum("ay,bx->abyx", rows, columns).reshape(nodes[0] * nodes[1], -1)
    return functions.astype(np.float32)


def global_model(
    patterns: np.ndarray | HadamardOperator, shape: tuple[int, int], nodes: int | None
) -> GlobalModel:
    """The tents for this scan's pattern grid and what its k patterns see of them: ``patterns``
    is the k x n ±1 matrix, or the fast operator of Hadamard rows (never formed).

    ``nodes`` per side; None chooses it from the number of patterns (:func:`node_count`).
    """
    k = patterns.shape[0]
    if nodes is None:
        counts = (node_count(shape[0], k), node_count(shape[1], k))
    elif not 1 <= nodes <= min(shape):
        raise DualpixError(
            f"--global-nodes {nodes} must be from 1 to the pattern grid's shorter side "
            f"({min(shape)})"
        )
    else:
        counts = (nodes, nodes)
    functions = tents(shape, counts)
    seen = np.empty((k + 1, len(functions)))
    seen[0] = np.sqrt(k) * functions.sum(axis=1, dtype=np.float64)
    if isinstance(patterns, HadamardOperator):  # its bits depend on the shapes alone
        seen[1:] = patterns.forward(functions.T.astype(np.float64))
    else:  # a sparse product (4 tents per cell at most): one thread, the same bits anywhere
        sparse = scipy.sparse.csr_matrix(functions.astype(np.float64))
        for first in range(0, k, SEEN_ROWS):  # each row's sums alone: the same bits
            rows = np.asarray(patterns[first : first + SEEN_ROWS], dtype=np.float64)
            seen[1 + first : 1 + first + len(rows)] = (sparse @ rows.T).T
    return GlobalModel(functions, seen)


def fit_global(
    first: BlockSolution,
    basis: Any,
    y: Any,
    tol: Any,
    flood: Any,
    noise: Any,
    pursue: Callable[..., tuple[BlockSolution, Any]],
    atoms: list[Any],
    totals: list[Any],
    seen: Any,
    atoms_seen: list[Any],
    screening: tuple[Any, Any],
    held_rows: int,
    xp: Any = np,
) -> tuple[BlockSolution, Any, Any]:
    """A block's pixels with their global part: the solution, the basis index per pixel and
    the tent weights g (B, m), zero where the sparse ``first`` result is kept.

    ``first`` is the block's sparse result (``basis`` its basis per pixel), ``y`` (B, k) the
    measurements, ``tol`` their relative tolerances, ``flood`` (B,) the flood-lit values and
    ``noise`` (B,) σ per row; ``pursue(y, tol, flood)`` runs the sparse pursuit again on
    other measurements (``pursue(y, tol, flood, y Aᵀ)`` where that is known); ``seen`` is
    :attr:`GlobalModel.seen` on the device and ``atoms_seen`` per basis Aᵀ (A Wᵀ) (n, m)
    float64, what each atom's measurements share with each tent's; ``screening`` is y Aᵀ
    (B, n) in the first basis and (A Wᵀ)ᵀ Aᵀ (m, n): the second pursuit's y Aᵀ less its tents'
    light's is then a product with m rows, not a second one with k; ``held_rows`` is how many
    of the k rows the pursuit held back (the last ones; 0: none).
    """
    k = y.shape[1]
    weight = float(np.sqrt(k))
    weights = xp.zeros((len(y), seen.shape[1]), dtype=xp.float32)
    predicted = predicted_flood(first, _by_basis(totals, basis, first.cells, xp), xp)
    missed = xp.abs(predicted - flood)
    residual = xp.sum(first.residual.astype(xp.float64) ** 2, axis=1)
    at_noise = residual <= k * noise**2 * (1.0 + FIT_SIGMAS * np.sqrt(2.0 / k))
    fitted = ((first.stopped == TOLERANCE) | at_noise) & (
        missed <= FIT_SIGMAS * noise / weight + FLOOD_FLOOR * xp.abs(flood)
    )
    todo = xp.flatnonzero(~fitted)
    if len(todo) == 0:
        return first, basis, weights
    rows = xp.concatenate([(weight * (flood - predicted))[:, None], first.residual], axis=1)
    rows = rows[todo].astype(xp.float64)
    start = xp.linalg.lstsq(seen, rows.T, rcond=None)[0].T  # the light the residual holds
    support, support_basis = select_rows(first, todo), basis[todo]
    again = xp.flatnonzero(~_trusted(support, y[todo], held_rows, xp))
    if len(again):
        second, second_basis = _second_pursuit(
            todo[again], start[again], y, tol, flood, pursue, seen, screening, xp
        )
        support = replace_rows(support, second, again, xp)
        support_basis[again] = second_basis
    augmented = xp.concatenate([(weight * flood[todo])[:, None], y[todo]], axis=1)
    values, tent_weights, joint_rss = _joint_fit(
        support, support_basis, augmented, atoms, totals, seen, atoms_seen, weight, xp
    )
    first_rss = xp.sum(rows**2, axis=1)
    extra = support.size - first.size[todo] + seen.shape[1]
    better = first_rss - joint_rss > 2.0 * extra * noise[todo].astype(xp.float64) ** 2
    chosen = xp.flatnonzero(better)
    joint = select_rows(support, chosen)
    joint.values = values[chosen].astype(xp.float32)
    where = todo[chosen]
    solution = replace_rows(first, joint, where, xp)
    basis = basis.copy()
    basis[where] = support_basis[chosen]
    weights[where] = tent_weights[chosen].astype(xp.float32)
    return solution, basis, weights


def _trusted(first: BlockSolution, y: Any, held_rows: int, xp: Any) -> Any:
    """Which sparse results hold their pixel's direct cells, so that their support is fitted
    with the tents as it is, without a second pursuit.

    One that ended at its atom budget or its iterations was still improving: its support is
    spent on cells that imitate the slow light. One that leaves more than UNEXPLAINED of its
    held-back rows' norm is far from sparse (lit mostly by interreflection): its few cells fit
    the slow light or noise. The others ended where their held-back rows (or their noise level)
    stopped them, after the direct cells, which stand far above the slow light's cross-talk.
    """
    ended = (first.stopped == _BUDGET) | (first.stopped == _ITERATIONS)
    scale = row_norms(y[:, y.shape[1] - held_rows :] if held_rows else y, xp)
    return ~ended & (first.error <= UNEXPLAINED * scale)


def _second_pursuit(
    pixels: Any,
    start: Any,
    y: Any,
    tol: Any,
    flood: Any,
    pursue: Callable[..., tuple[BlockSolution, Any]],
    seen: Any,
    screening: tuple[Any, Any],
    xp: Any,
) -> tuple[BlockSolution, Any]:
    """The sparse pursuit of ``pixels`` again, on their measurements less the light of their
    first tent weights ``start``: the direct support that slow light no longer disguises."""
    weight = float(np.sqrt(y.shape[1]))
    less = y[pixels] - (start @ seen[1:].T).astype(xp.float32)
    norms = xp.sqrt(xp.sum(y[pixels].astype(xp.float64) ** 2, axis=1))
    less_norms = xp.sqrt(xp.sum(less.astype(xp.float64) ** 2, axis=1))
    again_tol = xp.maximum(tol[pixels] * norms / xp.maximum(less_norms, 1e-300), RESIDUAL_FLOOR)
    again_flood = flood[pixels] - start @ seen[0] / weight
    screened, tents_screened = screening
    again_screened = screened[pixels] - xp.matmul(start.astype(xp.float32), tents_screened)
    return pursue(less, again_tol.astype(xp.float32), again_flood, again_screened)


def _by_basis(tables: list[Any], basis: Any, cells: Any, xp: Any) -> Any:
    """``tables[basis[b]][cells[b]]`` for every pixel b: a row of each pixel's own basis."""
    out = tables[0][cells]
    for index in range(1, len(tables)):
        rows = xp.flatnonzero(basis == index)
        if len(rows):
            out[rows] = tables[index][cells[rows]]
    return out


def _joint_fit(
    solution: BlockSolution,
    basis: Any,
    augmented: Any,
    atoms: list[Any],
    totals: list[Any],
    seen: Any,
    atoms_seen: list[Any],
    weight: float,
    xp: Any,
) -> tuple[Any, Any, Any]:
    """Least squares over each pixel's support and all tents, flood row included: the support's
    values (B, s), the tent weights (B, m) and the residual sum of squares (B,).

    ``augmented`` (B, k + 1) is the flood row (√k f) and the measurements. The normal equations
    are solved in float64, BATCH pixels at a time (their columns are B x s x (k + 1) floats),
    pixels taken in order of support size so that a batch's supports are padded little. The
    support's products with the tents are looked up in ``atoms_seen``, not made again, and the
    tents' block S = seenᵀ seen, the same for every pixel, is eliminated once (its Cholesky
    factor L): each pixel solves only its support's Schur complement G − C S⁻¹ Cᵀ, s x s
    instead of (s + m) x (s + m).
    """
    count = len(solution.size)
    m = seen.shape[1]
    values = xp.zeros(solution.cells.shape)
    tent_weights = xp.zeros((count, m))
    rss = xp.zeros(count)
    shared = seen.T @ seen
    tents = xp.arange(m)
    shared[tents, tents] += RIDGE * xp.mean(shared[tents, tents])
    inverse_factor = xp.linalg.inv(xp.linalg.cholesky(shared))  # L⁻¹: S⁻¹ = L⁻ᵀ L⁻¹
    order = xp.argsort(solution.size, kind="stable")
    for start in range(0, count, BATCH):
        part = order[start : start + BATCH]
        size = solution.size[part]
        width = max(int(size.max()), 1)
        cells = solution.cells[part, :width]
        present = xp.arange(width)[None, :] < size[:, None]
        columns = xp.zeros((len(cells), width, augmented.shape[1]))
        cross = xp.zeros((len(cells), width, m))
        for index in range(len(atoms)):
            rows = xp.flatnonzero(basis[part] == index)
            if len(rows) == 0:
                continue
            chosen = cells[rows]
            columns[rows, :, 1:] = atoms[index].take(chosen)
            columns[rows, :, 0] = weight * totals[index][chosen]
            cross[rows] = atoms_seen[index][chosen]
        columns *= present[:, :, None]
        cross += columns[:, :, :1] * seen[0]  # the flood row's share
        cross *= present[:, :, None]
        target = augmented[part].astype(xp.float64)
        gram = columns @ columns.transpose(0, 2, 1)
        pixel, slot = xp.nonzero(~present)
        gram[pixel, slot, slot] = 1.0  # a padded slot: its value solves to 0
        diagonal = xp.arange(width)
        scale = xp.maximum(xp.mean(gram[:, diagonal, diagonal], axis=1), 1e-300)
        gram[:, diagonal, diagonal] += RIDGE * scale[:, None]
        whitened = cross @ inverse_factor.T  # C L⁻ᵀ
        whitened_right = (target @ seen) @ inverse_factor.T  # L⁻¹ times the tents' right side
        reduced = gram - whitened @ whitened.transpose(0, 2, 1)
        right = xp.einsum("bsk,bk->bs", columns, target)
        right -= xp.einsum("bsm,bm->bs", whitened, whitened_right)
        support_values = xp.linalg.solve(reduced, right[:, :, None])[:, :, 0]
        tents_values = (
            whitened_right - xp.einsum("bs,bsm->bm", support_values, whitened)
        ) @ inverse_factor
        values[part, :width] = support_values
        tent_weights[part] = tents_values
        residual = target - xp.einsum("bsk,bs->bk", columns, support_values)
        residual -= tents_values @ seen.T
        rss[part] = xp.sum(residual**2, axis=1)
    return values, tent_weights, rss


def shared_weights(
    weights: np.ndarray,
    noise: np.ndarray,
    seen: np.ndarray,
    camera_shape: tuple[int, int] | None = None,
) -> np.ndarray:
    """The tent weights G (r, m) with their noise shared out across camera pixels.

    Each pixel's own estimate carries noise σᵢ² (SᵀS)⁻¹ (S = ``seen``), far more than a half
    plane or a spot relit from many pixels can bear. Whitened by it, the noise is about i.i.d.
    N(0, 1), and light that many pixels see stands out of it as a few large singular values.
    Global light is smooth across the image (neighbouring pixels see nearly the same walls),
    so it is shared tile by tile (:data:`TILE`): a tile's light is of lower rank than the
    whole image's, whose spectrum falls slowly, so fewer of its components drown in the noise.
    The tiles of four tilings, offset by half a tile, are averaged: every pixel shares with
    neighbours on all sides. Without a ``camera_shape`` (rows not laid out as an image), all
    pixels form one tile. Pixels without a global part, and scans without noise, are left as
    they are.
    """
    rows = np.flatnonzero(np.any(weights != 0, axis=1))
    sigma = np.asarray(noise, dtype=np.float64)[rows]
    if len(rows) < 2 or not np.any(sigma > 0):
        return weights
    sigma = np.maximum(sigma, SIGMA_FLOOR * sigma.max())
    values, vectors = np.linalg.eigh(seen.T @ seen)
    values = np.maximum(values, RIDGE * values.max())
    root = (vectors * np.sqrt(values)) @ vectors.T
    inverse_root = (vectors / np.sqrt(values)) @ vectors.T
    whitened = (weights[rows].astype(np.float64) / sigma[:, None]) @ root
    tilings = _tilings(rows, camera_shape)
    tiles = []
    for tile in tilings:
        order = np.argsort(tile, kind="stable")
        tiles += np.split(order, np.flatnonzero(np.diff(tile[order])) + 1)
    shared = np.zeros_like(whitened)
    # LAPACK lets go of the GIL: threads share the tiles out, and the sums follow the tiles'
    # order, so the bits are those of one thread
    with ThreadPoolExecutor(os.cpu_count() or 1) as pool:
        low_ranks = pool.map(lambda members: _shrunk(whitened[members]), tiles)
        for members, low_rank in zip(tiles, low_ranks, strict=True):
            shared[members] += low_rank
    shared /= len(tilings)
    out = weights.copy()
    out[rows] = ((shared @ inverse_root) * sigma[:, None]).astype(weights.dtype)
    return out


def _tilings(rows: np.ndarray, camera_shape: tuple[int, int] | None) -> list[np.ndarray]:
    """Each of ``rows``' pixels' tile in each tiling: four tilings of TILE x TILE pixels,
    offset by half a tile; one tile of all pixels without the camera's layout."""
    if camera_shape is None:
        return [np.zeros(len(rows), dtype=np.int64)]
    y, x = np.divmod(rows, camera_shape[1])
    half = TILE // 2
    columns = -(-(camera_shape[1] + half) // TILE)  # tiles per row in any tiling
    offsets = ((0, 0), (0, half), (half, 0), (half, half))
    return [((y + dy) // TILE) * columns + (x + dx) // TILE for dy, dx in offsets]


def _shrunk(whitened: np.ndarray) -> np.ndarray:
    """A matrix of low rank plus i.i.d. N(0, 1) noise with each singular value shrunk by what
    the noise adds to it (:func:`shrunk_singular_values`): a component kept whole keeps its
    share of every pixel's noise, which a half plane relit from many pixels adds up."""
    left, singular, right = np.linalg.svd(whitened, full_matrices=False)
    return (left * shrunk_singular_values(singular, whitened.shape)) @ right


def shrunk_singular_values(singular: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """The singular values of a low-rank matrix estimated from those of ``shape``'s matrix plus
    i.i.d. N(0, 1) noise: Gavish and Donoho's shrinker for least squared error (Frobenius
    loss; "Optimal Shrinkage of Singular Values", IEEE Trans. Inf. Theory 63(4), 2017,
    arXiv:1405.7511), sqrt((y² − β − 1)² − 4β) / y for y = s / √(larger side) above the
    noise's bulk edge 1 + √β (β = smaller side / larger side), 0 below it. A singular value far
    above the edge is kept nearly whole (noise-free scans are left as they were)."""
    larger = max(shape)
    beta = min(shape) / larger
    scaled = singular / np.sqrt(larger)
    above = scaled > 1.0 + np.sqrt(beta)
    squared = np.where(above, scaled**2 - beta - 1.0, 0.0)
    kept = np.sqrt(np.maximum(squared**2 - 4.0 * beta, 0.0)) / np.where(above, scaled, 1.0)
    return np.where(above, kept * np.sqrt(larger), 0.0)
