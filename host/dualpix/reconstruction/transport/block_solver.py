"""One block of camera pixels: which cells each pixel's pursuit may use, and the pursuits.

A pixel pursues over a pool of candidate cells, those most correlated with its measurements
(sure independence screening: a reflectance function's support stands far above the
cross-talk of ±1 patterns). Small coefficients hide under that cross-talk, so a pixel that does
not reach its noise level gets a better pool and pursues again:

- *grow*: the neighbours, in the basis's 2-D layout, of the atoms it found. Direct light from
  a projector cell lands in a compact blur footprint, so the weak edge of a reflectance function
  lies next to its strong core (and wavelet coefficients cluster in space the same way);
- *rescreen*: its residual correlated with every cell, where what the large atoms hid shows.

A new pursuit replaces the old one only if it fits better. A pixel that still cannot reach its
noise level finally pursues with held-back rows deciding where it stops. Everything here is
written against an array module ``xp`` (numpy or CuPy).
"""

from dataclasses import dataclass
from typing import Any

import numpy as np

from dualpix.reconstruction.solvers.batched import (
    STOP_REASONS,
    BatchResult,
    Rule,
    batch_pursuit,
    row_norms,
)

SEED = 5.0
"""cells correlating above SEED x ||y|| (the cross-talk's standard deviation with ±1 patterns)
are support: their neighbourhoods join the first pool"""
RESCREENS = 3
"""times a pixel that has not reached its noise level may correlate its residual with every
cell; it does again only while the last time found a cell above AGAIN_SEED and improved its
fit"""
AGAIN_SEED = 10.0
"""a screening whose strongest cell correlates above AGAIN_SEED x ‖r‖ found cells hidden by
large atoms, and the next may find more. Among n cells the largest cross-talk of what no
sparse support holds (light spread over many cells, noise) reaches 4-6 ‖r‖: pixels whose
hidden cells stood no higher gained from a further screening 1 time in 30 (measured:
docs/performance.md, 'Design measurements')"""
ROUND_LIMIT = 0.5
"""only a pixel whose pursuit explains more than half of its (held-back) measurements screens
again: one that does not is far from sparse (lit by interreflection alone), and a better pool
cannot change that. Nor does a pixel that spent its whole budget screen again: there a new pool
gained nothing (measured: docs/performance.md, 'Design measurements')"""
SETTLED = 0.01
"""with a global part to follow, a pixel whose pursuit predicts its held-back rows within this
share of their norm but misses its flood-lit value by more than GLOBAL_SHARE is not
re-screened (``_left_to_tents``)"""
GLOBAL_SHARE = 0.1
"""of a pixel's flood-lit value: light this far beyond what its sparse result holds, while its
±1 rows are explained (SETTLED), is light the ±1 patterns barely see: global light, which the
tents hold. A re-screening of such a pixel finds cells that imitate it: leaving it out cut 7 %
of a whole corner run's CPU and moved its relit patterns by 0.003 points (measured:
docs/performance.md, 'Global pixels left to the tents')"""
GROW_RADIUS = 2
"""cells on each side of a found atom that join the pool (5 x 5 around it)"""
GROW_CORE = 0.1
"""atoms at least this share of the largest coefficient seed the growth"""
SAMPLE = 16
"""every SAMPLE-th cell of a row sets the threshold that cuts a top-k's cells (``_top``)"""
BATCH = 64
"""pixels pursued together: bounds the gathered pool atoms to BATCH x pool x k floats"""
RESIDUAL_FLOOR = 1e-6
"""relative residual at which a noise-free pixel counts as fitted (float32 data)"""
TOLERANCE = STOP_REASONS.index("tolerance")
_BUDGET = STOP_REASONS.index("budget")


@dataclass
class BlockSolution:
    """Per pixel of a block: its nonzero cells and values (first ``size[b]``), how it ended."""

    cells: Any
    values: Any
    size: Any
    iterations: Any
    stopped: Any
    residual: Any
    """y − A x on every row"""
    error: Any
    """held-back rows' prediction error (or ‖residual‖ without held-back rows): lower is better"""


def solve_in_bases(
    atoms: list[Any],
    totals: list[Any],
    y: Any,
    tol: Any,
    flood: Any,
    layout: tuple[int, int],
    rule: Rule,
    pool: int,
    held_back: float,
    xp: Any = np,
    screened: Any = None,
    tents_follow: bool = False,
) -> tuple[BlockSolution, Any]:
    """A block solved in each basis of ``atoms`` (one Aᵀ per basis, the preferred first), each
    pixel keeping the result that promises the least relighting error: that result and the
    index of its basis.

    ``tents_follow``: the global part will fit these pixels next, so what only it can hold is
    left to it (``_left_to_tents``; ``flood`` must be given).

    ``screened`` is y Aᵀ in the first basis (B, n, signed) where the caller already has it (the
    global part derives it for its second pursuit); it is not changed.

    ``totals`` is Ψ 1 per basis (what each coefficient adds to a pixel's flood-lit value) and
    ``flood`` (B,) each pixel's measured flood-lit value T 1, which no pursuit fits: the ±1
    patterns hardly see a reflectance function's mean, but a photograph is mostly that (see
    ``_relight_score``). A pixel that reached its noise level is not pursued again. With one
    basis, ``totals`` and ``flood`` are not used.
    """
    correlations = None if screened is None else xp.abs(screened)
    given = flood if tents_follow else None
    best = solve_block(
        atoms[0], y, tol, layout, rule, pool, held_back, xp, correlations, given, totals[0]
    )
    basis = xp.zeros(len(y), dtype=xp.uint8)
    if len(atoms) == 1:
        return best, basis
    rows = held_back_rows(y.shape[1], held_back) or y.shape[1]
    score = _relight_score(best, totals[0], flood, rows, xp)
    for index in range(1, len(atoms)):
        todo = xp.flatnonzero(best.stopped != TOLERANCE)
        if len(todo) == 0:
            break
        trial = solve_block(
            atoms[index],
            y[todo],
            tol[todo],
            layout,
            rule,
            pool,
            held_back,
            xp,
            flood=None if given is None else given[todo],
            totals=totals[index],
        )
        trial_score = _relight_score(trial, totals[index], flood[todo], rows, xp)
        improved = xp.flatnonzero(trial_score < score[todo])
        where = todo[improved]
        best = replace_rows(best, select_rows(trial, improved), where, xp)
        score[where] = trial_score[improved]
        basis[where] = index
    return best, basis


def _relight_score(solution: BlockSolution, totals: Any, flood: Any, rows: int, xp: Any) -> Any:
    """(1ᵀe)² + ‖e‖² per pixel, e = t̂ − t its reflectance function's error: 4 x its expected
    squared error relighting a pattern with each cell lit or not at random, (1 + s) / 2.

    1ᵀe is the predicted flood-lit value less the measured one; ‖e‖² is what one ±1 pattern's
    prediction misses, on average over the ``rows`` rows ``solution.error`` is measured on
    (held-back rows, never fitted). Both are measured, not fitted, and in the same units in
    every basis, so the scores of different bases compare directly.
    """
    predicted = predicted_flood(solution, totals[solution.cells], xp)
    return (predicted - flood) ** 2 + solution.error**2 / rows


def predicted_flood(solution: BlockSolution, per_cell: Any, xp: Any) -> Any:
    """Each pixel's flood-lit value as its sparse row predicts it: Σ x_j (Ψ 1)_j, ``per_cell``
    (B, s) being (Ψ 1)_j of each of its cells in the pixel's basis."""
    present = xp.arange(solution.cells.shape[1])[None, :] < solution.size[:, None]
    return xp.sum(xp.where(present, solution.values * per_cell, 0.0), axis=1, dtype=xp.float64)


def unpursued(y: Any, held_rows: int, xp: Any) -> BlockSolution:
    """Every pixel of a block as a pursuit that found nothing: its residual is y, its error the
    norm of its held-back rows (of all rows without any)."""
    count = len(y)
    y = y.astype(xp.float32)
    return BlockSolution(
        xp.zeros((count, 1), dtype=xp.int64),
        xp.zeros((count, 1), dtype=xp.float64),
        xp.zeros(count, dtype=xp.int64),
        xp.zeros(count, dtype=xp.int64),
        xp.zeros(count, dtype=xp.int8),
        y,
        row_norms(y[:, y.shape[1] - held_rows :] if held_rows else y, xp),
    )


def held_back_rows(k: int, held_back: float) -> int:
    """How many of the k rows a pursuit holds back to decide where it stops (0: none)."""
    return round(held_back * k) if held_back > 0 else 0


def solve_block(
    atoms: Any,
    y: Any,
    tol: Any,
    layout: tuple[int, int],
    rule: Rule,
    pool: int,
    held_back: float,
    xp: Any = np,
    correlations: Any = None,
    flood: Any = None,
    totals: Any = None,
) -> BlockSolution:
    """Reflectance functions of a block: ``atoms`` Aᵀ (n, k; ``transport.atoms``), ``y`` (B, k),
    ``tol`` (B,).

    ``layout`` is the basis's 2-D coefficient layout (the pattern grid), ``pool`` the cells per
    pixel, ``held_back`` the share of rows held back to decide where pursuits stop (0: none).
    ``correlations`` is |y Aᵀ| (B, n) float32 where already known (it is used as scratch).
    ``flood`` (B,), the flood-lit values, is given where a global part fits the pixels next
    (with ``totals``, the basis's Ψ 1): pixels whose only unexplained light is global are then
    not re-screened (``_left_to_tents``).
    """
    y = y.astype(xp.float32)
    fit = y.shape[1] - held_back_rows(y.shape[1], held_back) if held_back > 0 else None
    if correlations is None:
        correlations = xp.abs(atoms.correlate(y))
    pools = _pools(correlations, *_seeds(correlations, row_norms(y, xp), xp), layout, pool, xp)
    best = _pursue(atoms, pools, y, tol, rule, fit, xp)
    scale = row_norms(y[:, fit:] if fit is not None else y, xp)
    again = best.error < ROUND_LIMIT * scale
    if flood is not None:
        again &= ~_left_to_tents(best, totals, flood, scale, xp)
    todo = xp.flatnonzero(again)
    for _ in range(RESCREENS):
        todo = todo[(best.stopped[todo] != TOLERANCE) & (best.stopped[todo] != _BUDGET)]
        if len(todo) == 0:
            break
        residual = best.residual[todo]
        norms = row_norms(residual, xp)
        correlations = xp.abs(atoms.correlate(residual))
        seeds, found = _seeds(correlations, norms, xp)
        hidden = xp.flatnonzero(found.any(axis=1))
        todo, correlations = todo[hidden], correlations[hidden]
        if len(todo) == 0:
            break
        strong = xp.max(correlations, axis=1) > AGAIN_SEED * norms[hidden]
        cells, core = _support(best, todo, xp)
        cells = xp.concatenate([cells, seeds[hidden]], axis=1)
        core = xp.concatenate([core, found[hidden]], axis=1)
        pools = _pools(correlations, cells, core, layout, pool, xp)
        trial = _pursue(atoms, pools, y[todo], tol[todo], rule, fit, xp)
        best, todo = _better(best, trial, todo, strong, xp)
    return best


def _left_to_tents(solution: BlockSolution, totals: Any, flood: Any, scale: Any, xp: Any) -> Any:
    """Pixels whose pursuit explains their ±1 rows (held-back error within SETTLED of the
    held-back rows' ``scale``) but not their flood-lit value (off by more than GLOBAL_SHARE):
    what they lack is global light, which the ±1 patterns barely see and the tents hold."""
    predicted = predicted_flood(solution, totals[solution.cells], xp)
    missed = xp.abs(predicted - flood) > GLOBAL_SHARE * xp.abs(flood)
    return missed & (solution.error < SETTLED * scale)


def _seeds(correlations: Any, norms: Any, xp: Any) -> tuple[Any, Any]:
    """Cells correlating far above the cross-talk of rows of these ``norms`` (±1 patterns:
    ‖y‖): (B, s) cells and which are real."""
    return _padded(correlations > SEED * norms[:, None], xp)


def _pursue(
    atoms: Any, pools: Any, y: Any, tol: Any, rule: Rule, fit: int | None, xp: Any
) -> BlockSolution:
    """Batched pursuits over the pools, BATCH pixels at a time."""
    parts = []
    for start in range(0, len(pools), BATCH):
        chunk = pools[start : start + BATCH]
        result = batch_pursuit(
            atoms.take(chunk),
            y[start : start + BATCH],
            tol[start : start + BATCH],
            rule,
            fit,
            xp,
        )
        parts.append(_solution(chunk, result, xp))
    return _concatenate(parts, xp)


def _solution(pools: Any, result: BatchResult, xp: Any) -> BlockSolution:
    cells = xp.take_along_axis(pools, result.positions, axis=1)
    return BlockSolution(
        cells,
        result.coefficients,
        result.size,
        result.iterations,
        result.stopped,
        result.residual,
        result.error,
    )


def _concatenate(parts: list[BlockSolution], xp: Any) -> BlockSolution:
    width = max(part.cells.shape[1] for part in parts)

    def padded(values: Any) -> Any:
        return xp.pad(values, ((0, 0), (0, width - values.shape[1])))

    return BlockSolution(
        xp.concatenate([padded(p.cells) for p in parts]),
        xp.concatenate([padded(p.values) for p in parts]),
        *(
            xp.concatenate([getattr(p, name) for p in parts])
            for name in ("size", "iterations", "stopped", "residual", "error")
        ),
    )


def _better(
    best: BlockSolution, trial: BlockSolution, todo: Any, strong: Any, xp: Any
) -> tuple[BlockSolution, Any]:
    """``trial`` for the pixels ``todo`` where it does better than ``best``, and those of
    them that are ``strong`` (may screen again)."""
    improved = trial.error < best.error[todo]
    solution = replace_rows(best, select_rows(trial, xp.flatnonzero(improved)), todo[improved], xp)
    return solution, todo[improved & strong]


def replace_rows(best: BlockSolution, new: BlockSolution, where: Any, xp: Any) -> BlockSolution:
    width = max(best.cells.shape[1], new.cells.shape[1])
    out = _widen(best, width, xp)
    new = _widen(new, width, xp)
    for name, value in vars(new).items():
        getattr(out, name)[where] = value
    return out


def select_rows(solution: BlockSolution, rows: Any) -> BlockSolution:
    return BlockSolution(*(value[rows] for value in vars(solution).values()))


def _widen(solution: BlockSolution, width: int, xp: Any) -> BlockSolution:
    extra = width - solution.cells.shape[1]
    if extra == 0:
        return solution
    return BlockSolution(
        xp.pad(solution.cells, ((0, 0), (0, extra))),
        xp.pad(solution.values, ((0, 0), (0, extra))),
        *list(vars(solution).values())[2:],
    )


def _padded(mask: Any, xp: Any, counts: Any = None) -> tuple[Any, Any]:
    """The true entries of each row of ``mask`` as (B, s) column indices and a presence mask;
    ``counts``, the true entries per row, where the caller has them.

    One flat search, then rows and columns divided out: far cheaper than a 2-D nonzero of a
    block's (B, n) mask (measured: docs/performance.md, 'Design measurements')."""
    found = xp.flatnonzero(mask)
    rows, cells = found // mask.shape[1], found % mask.shape[1]
    if counts is None:
        counts = mask.sum(axis=1)
    width = max(int(counts.max()) if len(counts) else 0, 1)
    slots = xp.arange(len(rows)) - (xp.cumsum(counts) - counts)[rows]
    padded = xp.zeros((len(mask), width), dtype=xp.int64)
    present = xp.zeros((len(mask), width), dtype=bool)
    padded[rows, slots] = cells
    present[rows, slots] = True
    return padded, present


def _support(best: BlockSolution, todo: Any, xp: Any) -> tuple[Any, Any]:
    """The atoms found for pixels ``todo``, and which seed growth (>= GROW_CORE of the largest)."""
    cells = best.cells[todo]
    values = xp.abs(best.values[todo])
    present = xp.arange(cells.shape[1])[None, :] < best.size[todo][:, None]
    core = present & (values >= GROW_CORE * xp.max(values * present, axis=1, keepdims=True))
    return cells, core


def _pools(
    correlations: Any, cells: Any, core: Any, layout: tuple[int, int], size: int, xp: Any
) -> Any:
    """``size`` cells per pixel: half for its core cells and their neighbourhoods (ranked by
    correlation), the rest, and any room left, by correlation alone.

    Neighbourhoods are compact for real reflectance functions but need not be, so they never
    crowd out the cells that correlate most. The ranking is done in place (mark, partition,
    restore), so no second (B, n) array is made; cells that are not grown point at the pixel's
    top cell, which is in every pool.
    """
    count = len(correlations)
    rows = xp.arange(count)[:, None]
    anchor = xp.argmax(correlations, axis=1)[:, None]
    neighbours, inside = _neighbours(cells, layout, xp)
    grown = xp.where(core[:, :, None] & inside, neighbours, anchor[:, :, None]).reshape(count, -1)
    kept = xp.where(core, cells, anchor)
    grown_values, kept_values = correlations[rows, grown], correlations[rows, kept]
    peak = correlations[rows, anchor]
    correlations[rows, grown] = grown_values + 2 * peak
    correlations[rows, kept] = xp.inf
    crowded = bool(xp.any(xp.sum(correlations >= 2 * peak, axis=1) > size // 2))
    first = _top(correlations, size if not crowded else size // 2, xp)
    correlations[rows, grown] = grown_values
    correlations[rows, kept] = kept_values
    if not crowded:  # the usual case: one partition gives the same pools
        return first
    taken = correlations[rows, first]
    correlations[rows, first] = -1.0
    second = _top(correlations, size - size // 2, xp)
    correlations[rows, first] = taken
    return xp.concatenate([first, second], axis=1)


def _neighbours(cells: Any, layout: tuple[int, int], xp: Any) -> tuple[Any, Any]:
    """Cells within GROW_RADIUS of each cell in the 2-D layout (…, offsets), and which exist."""
    h, w = layout
    span = xp.arange(-GROW_RADIUS, GROW_RADIUS + 1)
    dy, dx = (span[:, None] + 0 * span[None, :]).ravel(), (0 * span[:, None] + span).ravel()
    row = cells[..., None] // w + dy
    col = cells[..., None] % w + dx
    inside = (row >= 0) & (row < h) & (col >= 0) & (col < w)
    return xp.where(inside, row * w + col, 0), inside


def _top(score: Any, count: int, xp: Any) -> Any:
    """The ``count`` highest-scoring cells of each row (in no particular order).

    Partitioning all n cells of a row costs several passes over it, so only the cells above a
    threshold that about twice ``count`` of them pass are partitioned: the threshold is read
    off every SAMPLE-th cell. A row the sample misjudges (fewer than ``count`` pass, or over
    8 x ``count``: ties) is partitioned whole.
    """
    n = score.shape[1]
    if count >= n:
        return xp.broadcast_to(xp.arange(n), score.shape).copy()
    sample = score[:, ::SAMPLE]
    rank = sample.shape[1] - (2 * count // SAMPLE + 1)
    if rank < 0:
        return _partitioned(score, count, xp)
    passed = score >= xp.partition(sample, rank, axis=1)[:, rank : rank + 1]
    passing = passed.sum(axis=1)
    whole = (passing < count) | (passing > 8 * count)
    if bool(whole.all()):
        return _partitioned(score, count, xp)
    passed[whole] = False
    cells, present = _padded(passed, xp, xp.where(whole, 0, passing))
    values = xp.where(present, score[xp.arange(len(score))[:, None], cells], -xp.inf)
    top = xp.take_along_axis(cells, _partitioned(values, count, xp), axis=1)
    if bool(whole.any()):
        top[whole] = _partitioned(score[whole], count, xp)
    return top


def _partitioned(score: Any, count: int, xp: Any) -> Any:
    """The columns of each row's ``count`` highest scores, by one partition of the row."""
    n = score.shape[1]
    return xp.argpartition(score, n - count, axis=1)[:, n - count :]
