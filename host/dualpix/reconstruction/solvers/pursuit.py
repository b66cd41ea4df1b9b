"""Greedy pursuits (ROMP and OMP) sharing one engine with a progressive Cholesky factorisation.

Each iteration correlates the residual with every column (one product with Aᵀ), picks atoms by a
selection rule, extends the (inverse) Cholesky factor of the support's Gram matrix by a block (no
least squares solved afresh) and updates the residual. OMP is the rule "the single largest
correlation"; ROMP is "the comparable group of maximal energy" (Needell and Vershynin).
A is a matrix or a ``LinearOperator`` that is never formed (fast transforms): then the
correlations are its adjoint and the support's columns its images of unit vectors.
"""

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from dualpix.errors import DualpixError
from dualpix.reconstruction.operators import LinearOperator

Selector = Callable[[np.ndarray, int], np.ndarray]
Matmul = Callable[[np.ndarray, np.ndarray], np.ndarray]
_PIVOT_FLOOR = 1e-10
"""a new column whose squared pivot is below this fraction of its norm² counts as dependent"""


@dataclass(frozen=True)
class PursuitResult:
    """A sparse solution and why the pursuit stopped."""

    coefficients: np.ndarray
    support: np.ndarray
    iterations: int
    residual_norm: float
    stopped: str


def comparable_group(magnitudes: np.ndarray, cap: int | None = None) -> np.ndarray:
    """Positions (into ``magnitudes``, sorted non-increasing) of ROMP's chosen group.

    Among all contiguous runs i..j whose values are comparable (v[i] <= 2 v[j]) and at most
    ``cap`` long, return the one of maximal energy sum(v**2). For a fixed start the longest
    allowed run is the best one, and its end only moves right as the start does, so one sliding
    window finds the exact optimum (greedy disjoint runs can miss it).
    """
    values = np.asarray(magnitudes, dtype=np.float64)
    m = len(values)
    if m == 0 or values[0] <= 0:
        return np.empty(0, dtype=np.intp)
    cap = m if cap is None else max(1, min(cap, m))
    energy = np.concatenate([[0.0], np.cumsum(values**2)])
    # ends[i]: one past the last index j with values[j] >= values[i] / 2 (values non-increasing)
    ends = np.searchsorted(-values, -values / 2, side="right")
    ends = np.minimum(ends, np.arange(m) + cap)
    starts = np.arange(m)
    best = int(np.argmax(energy[ends] - energy[starts]))
    return np.arange(best, ends[best])


def romp(
    A: "np.ndarray | LinearOperator",
    y: np.ndarray,
    sparsity: int,
    group_cap: int | None = None,
    max_iterations: int | None = None,
    tol: float = 0.0,
    matmul: Matmul = np.matmul,
) -> PursuitResult:
    """Regularized OMP: add a comparable group of atoms per iteration.

    ``sparsity`` is the budget of nonzeros and also how many of the largest correlations form
    the candidate set J; ``group_cap`` limits the atoms added per iteration (the paper uses 15,
    with 10 iterations, for transport pixels); the pursuit stops early once
    ``||r|| <= tol * ||y||``. ``matmul`` computes the large products (with A, Aᵀ and the
    support's columns; ``backend.Products.matmul``: the same bits on any number of threads).
    """

    def select(correlations: np.ndarray, room: int) -> np.ndarray:
        count = min(sparsity, int(np.count_nonzero(correlations)))
        if count == 0:
            return np.empty(0, dtype=np.intp)
        top = np.argpartition(correlations, -count)[-count:]
        top = top[np.argsort(-correlations[top], kind="stable")]
        cap = room if group_cap is None else min(group_cap, room)
        return top[comparable_group(correlations[top], cap)]

    return _pursue(A, y, sparsity, select, max_iterations, tol, matmul)


def omp(
    A: "np.ndarray | LinearOperator",
    y: np.ndarray,
    sparsity: int,
    max_iterations: int | None = None,
    tol: float = 0.0,
    matmul: Matmul = np.matmul,
) -> PursuitResult:
    """Orthogonal matching pursuit: the single most correlated atom per iteration (``matmul``
    as for ``romp``)."""

    def select(correlations: np.ndarray, room: int) -> np.ndarray:
        best = int(np.argmax(correlations))
        return np.array([best]) if correlations[best] > 0 else np.empty(0, dtype=np.intp)

    return _pursue(A, y, sparsity, select, max_iterations, tol, matmul)


def _pursue(
    A: "np.ndarray | LinearOperator",
    y: np.ndarray,
    sparsity: int,
    select: Selector,
    max_iterations: int | None,
    tol: float,
    matmul: Matmul = np.matmul,
) -> PursuitResult:
    """The shared engine; ``select(|Aᵀr| with the support zeroed, room left)`` picks new atoms."""
    atoms = _ImplicitAtoms(A) if isinstance(A, LinearOperator) else _MatrixAtoms(A, matmul)
    y = np.asarray(y, dtype=np.float64)
    k, n = atoms.shape
    if y.shape != (k,):
        raise DualpixError(
            f"measurements have shape {y.shape}, expected ({k},) for A {atoms.shape}"
        )
    if not np.all(np.isfinite(y)):
        raise DualpixError("measurements contain NaN or infinity; remove or remeasure those")
    sparsity = int(min(sparsity, n, k))
    if sparsity < 1:
        raise DualpixError("the sparsity budget must be at least 1")
    factor = _GramCholesky(atoms, sparsity, matmul)
    residual = y.copy()
    y_norm = float(np.linalg.norm(y))
    coefficients = np.empty(0)
    iterations = 0
    stopped = "budget"
    while factor.size < sparsity:
        if np.linalg.norm(residual) <= tol * y_norm:
            stopped = "tolerance"
            break
        if max_iterations is not None and iterations >= max_iterations:
            stopped = "iterations"
            break
        correlations = np.abs(atoms.correlate(residual)).astype(np.float64)
        correlations[factor.support] = 0.0
        chosen = select(correlations, sparsity - factor.size)
        iterations += 1
        if len(chosen) == 0 or not factor.extend(chosen, y):
            stopped = "no-correlation"
            break
        coefficients = factor.solve()
        residual = y - matmul(factor.columns, coefficients.astype(atoms.dtype, copy=False))
    support = factor.support.copy()
    result = np.zeros(n)
    result[support] = coefficients
    return PursuitResult(result, support, iterations, float(np.linalg.norm(residual)), stopped)


class _MatrixAtoms:
    """The columns of a matrix A, correlated by ``matmul``."""

    def __init__(self, A: np.ndarray, matmul: Matmul):
        A = np.asarray(A)
        self._A = A if A.dtype in (np.float32, np.float64) else A.astype(np.float64)
        self._matmul = matmul
        self.shape, self.dtype = self._A.shape, self._A.dtype

    def correlate(self, residual: np.ndarray) -> np.ndarray:
        return self._matmul(self._A.T, residual.astype(self.dtype, copy=False))

    def columns(self, indices: np.ndarray) -> np.ndarray:
        return self._A[:, indices]


class _ImplicitAtoms:
    """The columns of an operator: Aᵀ r by its adjoint, A eⱼ by its forward map."""

    dtype = np.dtype(np.float64)

    def __init__(self, A: LinearOperator):
        self._A = A
        self.shape = A.shape

    def correlate(self, residual: np.ndarray) -> np.ndarray:
        return self._A.adjoint(residual)

    def columns(self, indices: np.ndarray) -> np.ndarray:
        units = np.zeros((self.shape[1], len(indices)))
        units[indices, np.arange(len(indices))] = 1.0
        return self._A.forward(units)


class _GramCholesky:
    """The support's columns of A, the inverse W = L⁻¹ of its Gram matrix's Cholesky factor,
    and z = W A_Iᵀ y, grown by blocks.

    Keeping W rather than L turns every triangular solve into a matrix product (numpy alone,
    no LAPACK round trips); the Gram matrix of a support of Bernoulli columns is well
    conditioned, and dependent columns are caught by their pivots before W is formed.
    """

    def __init__(self, atoms: "_MatrixAtoms | _ImplicitAtoms", capacity: int, matmul: Matmul):
        self._atoms = atoms
        self._matmul = matmul
        self._columns = np.empty((atoms.shape[0], capacity), dtype=atoms.dtype, order="F")
        self._inverse = np.zeros((capacity, capacity))
        self._projection = np.empty(capacity)
        self._support = np.empty(capacity, dtype=np.intp)
        self.size = 0

    @property
    def support(self) -> np.ndarray:
        return self._support[: self.size]

    @property
    def columns(self) -> np.ndarray:
        return self._columns[:, : self.size]

    def extend(self, indices: np.ndarray, y: np.ndarray) -> bool:
        """Add columns; those numerically dependent on the support are left out. Any added?"""
        s, m = self.size, len(indices)
        self._columns[:, s : s + m] = self._atoms.columns(indices)
        columns = self._columns[:, : s + m]
        products = self._matmul(columns.T, columns[:, s:]).astype(np.float64)
        cross, gram = products[:s], products[s:]
        w11 = self._inverse[:s, :s]
        l21t = w11 @ cross
        schur = gram - l21t.T @ l21t
        l22 = self._cholesky(schur, gram)
        if l22 is None:
            keep = self._independent(schur, gram)
            if len(keep) == 0:
                return False
            indices, l21t, m = indices[keep], l21t[:, keep], len(keep)
            self._columns[:, s : s + m] = self._columns[:, s + keep]
            l22 = self._cholesky(schur[np.ix_(keep, keep)], gram[np.ix_(keep, keep)])
        w22 = np.linalg.inv(l22)
        self._inverse[s : s + m, :s] = -w22 @ (l21t.T @ w11)
        self._inverse[s : s + m, s : s + m] = w22
        rhs = self._columns[:, s : s + m].T.astype(np.float64) @ y
        self._projection[s : s + m] = w22 @ (rhs - l21t.T @ self._projection[:s])
        self._support[s : s + m] = indices
        self.size = s + m
        return True

    @staticmethod
    def _cholesky(schur: np.ndarray, gram: np.ndarray) -> np.ndarray | None:
        """The factor of the new block, or None if a column is (numerically) dependent."""
        try:
            factor = np.linalg.cholesky(schur)
        except np.linalg.LinAlgError:
            return None
        if np.any(np.diag(factor) ** 2 <= _PIVOT_FLOOR * np.diag(gram)):
            return None
        return factor

    @classmethod
    def _independent(cls, schur: np.ndarray, gram: np.ndarray) -> np.ndarray:
        """Greedy choice of new columns whose pivots stay clear of round-off."""
        keep: list[int] = []
        for j in range(len(schur)):
            trial = [*keep, j]
            if cls._cholesky(schur[np.ix_(trial, trial)], gram[np.ix_(trial, trial)]) is not None:
                keep.append(j)
        return np.array(keep, dtype=np.intp)

    def solve(self) -> np.ndarray:
        """Least squares on the support: x = Wᵀ z, since (L Lᵀ) x = A_Iᵀ y."""
        s = self.size
        return self._inverse[:s, :s].T @ self._projection[:s]
