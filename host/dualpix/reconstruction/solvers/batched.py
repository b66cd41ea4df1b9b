"""Greedy pursuits for many small problems at once: one camera pixel per row of a batch.

Pixel b solves y_b ≈ A_b x_b over its own pool of candidate atoms A_b. All pixels iterate
together as stacked array operations, so there is no per-pixel Python work: the correlations,
ROMP's group rule, the progressive inverse Cholesky factor and the residuals are batched
products and elementwise steps (the batch form of OMP-Cholesky, Rubinstein, Zibulevsky and Elad
2008). Each pixel stops on its own; a stopped pixel's state no longer changes. The code is
written against an array module ``xp`` (numpy, or CuPy for a GPU) and runs unchanged on either.
"""

from dataclasses import dataclass
from typing import Any

import numpy as np

COMPACT = 0.5
"""when fewer than this share of a batch's pixels still run, the finished ones are set aside"""
HELD_BACK_PATIENCE = 3
"""iterations without a better prediction of the held-back rows before a pursuit that holds
rows back stops: fewer stop too early, more gain nothing (measured: docs/performance.md,
'Design measurements')"""
STEADY_HELD_BACK = 64
"""from this many held-back rows on, their error is steady enough to stop one iteration sooner
(HELD_BACK_PATIENCE − 1; its relative spread over h noisy rows is about 1/√(2h), 9 % at 64):
with 100 a whole Fig. 2 corner run took 6 % less CPU and relit as well, where 16 rows of a
small noisy scan relit its spot worse (measured: docs/performance.md, 'Global pixels left to
the tents')"""
PIVOT_FLOOR = 1e-10
"""a new atom whose squared pivot is below this fraction of its norm² counts as dependent"""
STOP_REASONS = ("running", "budget", "tolerance", "iterations", "no-correlation", "check")
_RUNNING, _BUDGET, _TOLERANCE, _ITERATIONS, _NO_CORRELATION, _HELD_BACK = range(6)


@dataclass(frozen=True)
class Rule:
    """Which atoms join the support per iteration, and how long a pursuit may run."""

    solver: str
    """"romp" (a comparable group of maximal energy) or "omp" (the single best atom)"""
    sparsity: int
    group_cap: int
    max_iterations: int

    @property
    def group(self) -> int:
        return self.group_cap if self.solver == "romp" else 1


@dataclass
class BatchResult:
    """Supports as positions into each pixel's pool, first ``size[b]`` entries valid."""

    positions: Any
    coefficients: Any
    size: Any
    iterations: Any
    stopped: Any
    """index into ``STOP_REASONS``"""
    residual: Any
    """y − A x on every row, for screening the residual again"""
    error: Any
    """how well the result does: the held-back rows' prediction error, or ‖residual‖ unchecked"""


def batch_pursuit(
    atoms: Any,
    y: Any,
    tol: Any,
    rule: Rule,
    fit: int | None = None,
    xp: Any = np,
) -> BatchResult:
    """Pursue every pixel of the batch: ``atoms`` (B, p, k) float32 pools as rows, ``y`` (B, k).

    Each pixel stops when ``||r|| <= tol[b] ||y_b||`` (on the rows fitted), at its budget, after
    ``rule.max_iterations``, or when nothing correlates. With ``fit`` < k, only the first
    ``fit`` rows are fitted and the rest are held back: the pursuit keeps the support that
    predicts them best and stops once ``HELD_BACK_PATIENCE`` iterations have not improved on it
    (cross-validation: Boufounos, Duarte and Baraniuk 2007); that support is then fitted on all
    rows, so no measurement is wasted.
    """
    state = _State(atoms, y, tol, rule, fit, xp)
    rows = xp.arange(len(y))
    parts: list[tuple[Any, BatchResult]] = []
    for _ in range(rule.max_iterations):
        state.stop_fitted()
        live = xp.flatnonzero(state.active)
        if len(live) < COMPACT * len(rows):
            # most pixels are done: set them aside, so iterations cost only what still runs
            done = xp.flatnonzero(~state.active)
            parts.append((rows[done], state.result(done)))
            state.keep(live)
            rows = rows[live]
        if len(live) == 0:
            break
        state.iterate()
    else:
        state.stop_fitted()
        state.stop(state.active, _ITERATIONS)
    parts.append((rows, state.result(xp.arange(len(rows)))))
    return _assembled(parts, len(y), xp)


def _assembled(parts: list[tuple[Any, BatchResult]], count: int, xp: Any) -> BatchResult:
    """One result in the original row order from the results of disjoint sets of rows."""
    width = max(part.positions.shape[1] for _, part in parts)
    fields = {}
    for name, example in vars(parts[-1][1]).items():
        shape = (count, width) if name in ("positions", "coefficients") else (count,)
        shape = shape + example.shape[1:] if name == "residual" else shape
        out = xp.zeros(shape, dtype=example.dtype)
        for rows, part in parts:
            value = getattr(part, name)
            if name in ("positions", "coefficients"):
                out[rows, : value.shape[1]] = value
            else:
                out[rows] = value
        fields[name] = out
    return BatchResult(**fields)


class _State:
    """The pursuit of a batch: supports, their atoms, W = L⁻¹ and z = W A_Iᵀ y per pixel."""

    def __init__(self, atoms: Any, y: Any, tol: Any, rule: Rule, fit: int | None, xp: Any):
        self.xp = xp
        self.atoms = atoms
        self.y = y.astype(xp.float32)
        self.rule = rule
        count, pool, k = atoms.shape
        self.fit = k if fit is None else fit
        self.capacity = min(rule.sparsity, pool, self.fit)
        room = self.capacity + rule.group
        self.positions = xp.zeros((count, room), dtype=xp.int64)
        self.columns = xp.zeros((count, room, k), dtype=xp.float32)
        self.inverse = xp.zeros((count, room, room), dtype=xp.float64)
        self.projection = xp.zeros((count, room), dtype=xp.float64)
        self.coefficients = xp.zeros((count, room), dtype=xp.float64)
        self.in_support = xp.zeros((count, pool), dtype=bool)
        self.size = xp.zeros(count, dtype=xp.int64)
        self.iterations = xp.zeros(count, dtype=xp.int64)
        self.stopped = xp.zeros(count, dtype=xp.int8)
        self.active = xp.ones(count, dtype=bool)
        self.residual = y[:, : self.fit].astype(xp.float32)
        self.y_fit = y[:, : self.fit].astype(xp.float64)
        self.holds_back = self.fit < k
        self.patience = HELD_BACK_PATIENCE - (k - self.fit >= STEADY_HELD_BACK)
        self.best_error = xp.full(count, xp.inf)
        self.best_size = xp.zeros(count, dtype=xp.int64)
        self.best_iteration = xp.zeros(count, dtype=xp.int64)
        self.best_coefficients = xp.zeros((count, room), dtype=xp.float64)
        self.target = tol * row_norms(self.y_fit, xp)

    _ROWS = (
        "atoms", "y", "positions", "columns", "inverse", "projection", "coefficients",
        "in_support", "size", "iterations", "stopped", "active", "residual", "y_fit",
        "best_error", "best_size", "best_iteration", "best_coefficients", "target",
    )  # fmt: skip

    def keep(self, rows: Any) -> None:
        """Go on with these pixels only."""
        for name in self._ROWS:
            setattr(self, name, getattr(self, name)[rows])

    def stop_fitted(self) -> None:
        """Budget reached, then residual at its target: the per-pixel stops before an iteration."""
        self.stop(self.size >= self.capacity, _BUDGET)
        self.stop(row_norms(self.residual, self.xp) <= self.target, _TOLERANCE)

    def stop(self, where: Any, reason: int) -> None:
        hit = where & self.active
        self.stopped[hit] = reason
        self.active &= ~hit

    def iterate(self) -> None:
        xp = self.xp
        fitted = self.atoms[:, :, : self.fit]
        correlations = xp.abs(xp.matmul(fitted, self.residual[:, :, None])[:, :, 0])
        correlations[self.in_support | ~self.active[:, None]] = 0.0
        chosen, valid = self._select(correlations)
        self.iterations += self.active
        kept = self._extend(chosen, valid)
        self.stop(~kept.any(axis=1), _NO_CORRELATION)
        s = int(self.size.max())
        self.coefficients[:, :s] = xp.matmul(
            self.inverse[:, :s, :s].transpose(0, 2, 1), self.projection[:, :s, None]
        )[:, :, 0]
        weights = self.coefficients[:, None, :s].astype(xp.float32)
        fitted_now = xp.matmul(weights, self.columns[:, :s, : self.fit])[:, 0]
        update = self.active[:, None]
        self.residual = xp.where(update, self.y[:, : self.fit] - fitted_now, self.residual)
        if self.holds_back:
            self._track_held_back(weights, s)

    def _select(self, correlations: Any) -> tuple[Any, Any]:
        """New pool positions (B, group) and which of them are real."""
        xp = self.xp
        room = self.capacity - self.size
        if self.rule.solver == "omp":
            best = xp.argmax(correlations, axis=1)[:, None]
            value = xp.take_along_axis(correlations, best, axis=1)
            return best, (value > 0) & (room[:, None] > 0)
        top, values = _largest(correlations, self.rule.sparsity, xp)
        caps = xp.minimum(self.rule.group_cap, room)
        start, length = comparable_groups(values.astype(xp.float64), caps, xp)
        offsets = xp.arange(self.rule.group_cap)
        picks = xp.minimum(start[:, None] + offsets, top.shape[1] - 1)
        return xp.take_along_axis(top, picks, axis=1), offsets < length[:, None]

    def _extend(self, chosen: Any, valid: Any) -> Any:
        """Add the valid chosen atoms not dependent on the support; which were kept.

        The new atoms are written after each support first, so one product gives both their
        cross products with the support and their own Gram block. Slots past a pixel's
        support hold stale atoms, but its factor and coefficients are zero there.
        """
        xp = self.xp
        count, group = chosen.shape
        s = int(self.size.max())
        pixels = xp.arange(count)[:, None]
        rows = self.size[:, None] + xp.arange(group)
        new = self.atoms[pixels, chosen]
        self.columns[pixels, rows] = new
        new_fit = new[:, :, : self.fit]
        products = xp.matmul(self.columns[:, : s + group, : self.fit], new_fit.transpose(0, 2, 1))
        products = products.astype(xp.float64)
        gram = products[pixels, rows]
        w11 = self.inverse[:, :s, :s]
        l21t = xp.matmul(w11, products[:, :s])
        schur = gram - xp.matmul(l21t.transpose(0, 2, 1), l21t)
        norms = xp.diagonal(gram, axis1=1, axis2=2)
        valid = valid & self.active[:, None]
        factor, kept = _cholesky_dropping(schur, norms, valid, xp)
        if bool((kept != valid).any()):
            # a dependent atom was left out: move the kept ones first, keeping their order
            order = xp.argsort(~kept, axis=1, kind="stable")
            kept = xp.take_along_axis(kept, order, axis=1)
            factor = _permute(factor, order, xp)
            chosen = xp.take_along_axis(chosen, order, axis=1)
            new = new[pixels, order]
            l21t = xp.take_along_axis(l21t, order[:, None, :], axis=2)
            self.columns[pixels, rows] = new
        mask = kept.astype(xp.float64)
        w22 = xp.linalg.inv(factor) * mask[:, :, None] * mask[:, None, :]
        w21 = -xp.matmul(w22, xp.matmul(l21t.transpose(0, 2, 1), w11))
        rhs = xp.matmul(new[:, :, : self.fit].astype(xp.float64), self.y_fit[:, :, None])
        z1 = self.projection[:, :s, None]
        z2 = xp.matmul(w22, rhs - xp.matmul(l21t.transpose(0, 2, 1), z1))[:, :, 0]
        self.inverse[pixels, rows, :s] = w21
        self.inverse[pixels[:, :, None], rows[:, :, None], rows[:, None, :]] = w22
        self.projection[pixels, rows] = z2
        self.positions[pixels, rows] = xp.where(kept, chosen, 0)
        hit, slot = xp.nonzero(kept)
        self.in_support[hit, chosen[hit, slot]] = True
        self.size += kept.sum(axis=1)
        return kept

    def _track_held_back(self, weights: Any, s: int) -> None:
        """Track the support that best predicts the held-back rows; stop without progress."""
        xp = self.xp
        predicted = xp.matmul(weights, self.columns[:, :s, self.fit :])[:, 0]
        error = row_norms(self.y[:, self.fit :] - predicted, xp)
        better = self.active & (error < self.best_error)
        self.best_error = xp.where(better, error, self.best_error)
        self.best_size = xp.where(better, self.size, self.best_size)
        self.best_iteration = xp.where(better, self.iterations, self.best_iteration)
        self.best_coefficients[better] = self.coefficients[better]
        self.stop(self.iterations - self.best_iteration >= self.patience, _HELD_BACK)

    def result(self, rows: Any) -> BatchResult:
        """The outcome for these pixels; a held-back pursuit's best support refitted on all rows."""
        xp = self.xp
        size, coefficients = self.size[rows], self.coefficients[rows]
        stopped, error = self.stopped[rows], None
        if self.holds_back:
            # a pixel at its noise level keeps its last iterate; the others the iterate that
            # predicted the held-back rows best
            held_back_best = (self.best_iteration[rows] > 0) & (stopped != _TOLERANCE)
            shrunk = held_back_best & (self.best_size[rows] < size)
            stopped = xp.where(shrunk, _HELD_BACK, stopped).astype(xp.int8)
            size = xp.where(held_back_best, self.best_size[rows], size)
            held_back = row_norms(self.y[rows, self.fit :], xp)
            error = xp.where(self.best_iteration[rows] > 0, self.best_error[rows], held_back)
            coefficients = xp.where(
                held_back_best[:, None], self.best_coefficients[rows], coefficients
            )
        s = int(size.max()) if len(size) else 0
        keep = xp.arange(s)[None, :] < size[:, None]
        columns = self.columns[rows, :s]
        coefficients = coefficients[:, :s] * keep
        if self.holds_back:
            coefficients = coefficients + self._refit(rows, columns, coefficients, keep)
        fitted = xp.matmul(coefficients[:, None, :].astype(xp.float32), columns)[:, 0]
        residual = self.y[rows] - fitted
        return BatchResult(
            positions=self.positions[rows, :s],
            coefficients=coefficients,
            size=size,
            iterations=self.iterations[rows],
            stopped=stopped,
            residual=residual,
            error=row_norms(residual, xp) if error is None else error,
        )

    def _refit(self, rows: Any, columns: Any, coefficients: Any, keep: Any) -> Any:
        """The change from least squares on the fitted rows to least squares on all rows.

        With G = L Lᵀ the support's Gram matrix on the fitted rows (W = L⁻¹ is at hand) and C
        its held-back rows, the change is δ = Wᵀ Uᵀ (I + U Uᵀ)⁻¹ e, U = C Wᵀ and e the
        held-back residual (Woodbury): a system the size of the held-back rows, not a new
        Gram matrix of all rows.
        """
        xp = self.xp
        s = keep.shape[1]
        inverse = self.inverse[rows, :s, :s] * keep[:, :, None] * keep[:, None, :]
        held = columns[:, :, self.fit :].transpose(0, 2, 1).astype(xp.float64)
        predicted = xp.matmul(held, coefficients[:, :, None])[:, :, 0]
        error = self.y[rows, self.fit :].astype(xp.float64) - predicted
        u = xp.matmul(held, inverse.transpose(0, 2, 1))
        system = xp.matmul(u, u.transpose(0, 2, 1)) + xp.eye(held.shape[1])[None]
        solved = xp.linalg.solve(system, error[:, :, None])
        return xp.matmul(inverse.transpose(0, 2, 1), xp.matmul(u.transpose(0, 2, 1), solved))[
            :, :, 0
        ]


def row_norms(rows: Any, xp: Any = np) -> Any:
    """The Euclidean norm of each row, in float64."""
    return xp.sqrt(xp.sum(rows.astype(xp.float64) ** 2, axis=1))


def comparable_groups(values: Any, caps: Any, xp: Any = np) -> tuple[Any, Any]:
    """ROMP's group per row of ``values`` (B, J), each row sorted non-increasing: start, length.

    Among the contiguous runs i..j of a row whose values are comparable (v[i] <= 2 v[j]) and at
    most ``caps[b]`` long, the one of maximal energy sum(v²). For a fixed start the longest
    allowed run is best, so the run from each start ends at the last value >= v[i] / 2 (a
    prefix count, since rows are sorted) or at the cap. A row of zeros gets length 0.
    """
    count, width = values.shape
    ends = _halving_counts(values, xp)
    ends = xp.minimum(ends, xp.arange(width)[None, :] + caps[:, None])
    energy = xp.concatenate(
        [xp.zeros((count, 1)), xp.cumsum(values.astype(xp.float64) ** 2, axis=1)], axis=1
    )
    gains = xp.take_along_axis(energy, ends, axis=1) - energy[:, :width]
    start = xp.argmax(gains, axis=1)
    end = xp.take_along_axis(ends, start[:, None], axis=1)[:, 0]
    length = xp.where((values[:, 0] > 0) & (caps > 0), end - start, 0)
    return start, length


def _halving_counts(values: Any, xp: Any) -> Any:
    """Per entry i of each sorted row, how many entries of its row are >= v[i] / 2.

    One search over all rows at once: each row is scaled to [0, 1] and offset by twice its
    index, which keeps the flattened keys sorted and every row's searches inside that row.
    """
    count, width = values.shape
    scale = values[:, :1].astype(xp.float64)
    scaled = values / xp.where(scale > 0, scale, 1.0)
    offset = 2.0 * xp.arange(count)[:, None]
    keys = (offset - scaled).ravel()
    found = xp.searchsorted(keys, (offset - scaled / 2).ravel(), side="right")
    return found.reshape(count, width) - width * xp.arange(count)[:, None]


def _largest(values: Any, count: int, xp: Any) -> tuple[Any, Any]:
    """Positions and values of the ``count`` largest entries per row, in decreasing order."""
    count = min(count, values.shape[1])
    if count < values.shape[1]:
        top = xp.argpartition(-values, count - 1, axis=1)[:, :count]
    else:
        top = xp.broadcast_to(xp.arange(count), values.shape).copy()
    picked = xp.take_along_axis(values, top, axis=1)
    order = xp.argsort(-picked, axis=1, kind="stable")
    return xp.take_along_axis(top, order, axis=1), xp.take_along_axis(picked, order, axis=1)


def _cholesky_dropping(schur: Any, norms: Any, valid: Any, xp: Any) -> tuple[Any, Any]:
    """Cholesky factor of each (g, g) block, leaving out atoms whose pivot is round-off.

    Invalid atoms get a unit row and column, so the factor stays invertible and its inverse
    decouples them. Usually no valid atom is dependent and one batched factorisation does;
    otherwise atoms are taken greedily in order, one column of all blocks at a time.
    """
    group = schur.shape[1]
    unit = xp.eye(group, dtype=bool)[None]
    masked = xp.where(valid[:, :, None] & valid[:, None, :], schur, unit)
    try:
        factor = xp.linalg.cholesky(masked)
    except np.linalg.LinAlgError:
        factor = None
    if factor is not None:
        pivots = xp.diagonal(factor, axis1=1, axis2=2) ** 2
        if bool(xp.all(~valid | (pivots > PIVOT_FLOOR * norms))):
            return factor, valid
    return _greedy_cholesky(schur, norms, valid, xp)


def _greedy_cholesky(schur: Any, norms: Any, valid: Any, xp: Any) -> tuple[Any, Any]:
    """The factorisation column by column, dropping each atom whose pivot is too small."""
    count, group, _ = schur.shape
    factor = xp.zeros_like(schur)
    kept = xp.zeros((count, group), dtype=bool)
    for j in range(group):
        row = factor[:, j, :j]
        pivot = schur[:, j, j] - xp.sum(row**2, axis=1)
        ok = valid[:, j] & (pivot > PIVOT_FLOOR * norms[:, j])
        diagonal = xp.where(ok, xp.sqrt(xp.where(ok, pivot, 1.0)), 1.0)
        factor[:, j, :j] = row * ok[:, None]
        factor[:, j, j] = diagonal
        if j + 1 < group:
            below = (
                schur[:, j + 1 :, j] - xp.matmul(factor[:, j + 1 :, :j], row[:, :, None])[..., 0]
            )
            factor[:, j + 1 :, j] = xp.where(ok[:, None], below / diagonal[:, None], 0.0)
        kept[:, j] = ok
    return factor, kept


def _permute(matrices: Any, order: Any, xp: Any) -> Any:
    """Rows and columns of each (g, g) matrix in ``order`` (B, g)."""
    rows = xp.take_along_axis(matrices, order[:, :, None], axis=1)
    return xp.take_along_axis(rows, order[:, None, :], axis=2)
