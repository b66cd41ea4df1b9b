"""A block of camera pixels as the unit of transport work: what every block shares (Aᵀ in each
candidate basis, the solver settings), what one block gives back, and the one function that
solves it, which every runner calls.

A block's solution depends on nothing but the block, so the output does not depend on where,
in which order or on how many workers it ran.
"""

from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np

from dualpix.reconstruction.backend import array_module, to_host
from dualpix.reconstruction.solvers.batched import Rule
from dualpix.reconstruction.transport.atoms import DenseAtoms, HadamardAtoms
from dualpix.reconstruction.transport.block_solver import (
    held_back_rows,
    replace_rows,
    solve_in_bases,
    unpursued,
)
from dualpix.reconstruction.transport.global_light import fit_global

SPREAD = 2.0
"""a row spread over more than this many times the atom budget in cells skips the sparse
pursuit (``BlockProblem._spread``; measured: docs/performance.md, 'Where the time of a block
goes')"""


class BlockOutput(NamedTuple):
    """Per pixel of a block (numpy): nonzero cells and values (first ``size[b]``), how it ended,
    its held-back rows' prediction error, the index of the basis it is in and its weights of the
    global part's tents (B, m; m = 0 without a global part)."""

    cells: np.ndarray
    values: np.ndarray
    size: np.ndarray
    iterations: np.ndarray
    stopped: np.ndarray
    error: np.ndarray
    basis: np.ndarray
    weights: np.ndarray


Task = tuple[Any, np.ndarray, np.ndarray, np.ndarray | None, np.ndarray]
"""a block to solve: its key, its measurements y (B, k) float32, tolerances (B,), flood-lit
values (B,) (None where neither a second basis nor the global part needs them) and noise
levels σ (B,)"""
Runner = Callable[[Iterable[Task]], Iterator[tuple[Any, BlockOutput]]]


@dataclass
class BlockProblem:
    """What every block shares: Aᵀ (n x k, ``transport.atoms``) and Ψ 1 (n,) in each candidate
    basis, their 2-D layout (the pattern grid), the solver settings and, for a global part, what the
    patterns see of its tents (``GlobalModel.seen``; None: sparse rows only)."""

    atoms: tuple[DenseAtoms | HadamardAtoms, ...]
    totals: tuple[np.ndarray, ...]
    layout: tuple[int, int]
    rule: Rule
    pool: int
    held_back: float
    array_device: str = "cpu"
    seen: np.ndarray | None = None
    _on_device: Any = field(default=None, init=False, repr=False, compare=False)

    def _device_arrays(self, xp: Any) -> tuple:
        """Aᵀ and Ψ 1 per basis, ``seen``, what each atom's measurements share with each tent's
        per basis, Aᵀ (A Wᵀ) (n, m) float64, and the first basis's (A Wᵀ)ᵀ Aᵀ (m, n) float32 for
        the second pursuit's screening, on the array module (made once per process)."""
        atoms = [atoms.on(xp) for atoms in self.atoms]
        totals = [xp.asarray(totals) for totals in self.totals]
        if self.seen is None:
            return atoms, totals, None, None, None
        seen = xp.asarray(self.seen)
        atoms_seen = [one.times(seen[1:]) for one in atoms]
        tents_screened = xp.ascontiguousarray(atoms_seen[0].T.astype(xp.float32))
        return atoms, totals, seen, atoms_seen, tents_screened

    def _held_rows(self, y: Any) -> int:
        return held_back_rows(y.shape[1], self.held_back)

    def _first_pursuit(
        self, pursue: Callable, y: Any, tol: Any, flood: Any, screened: Any, xp: Any
    ) -> tuple[Any, Any]:
        """The sparse pursuit of the block's rows that are not spread (``_spread``); the spread
        ones as pursuits that found nothing (basis 0)."""
        spread = self._spread(y, flood, xp)
        if not bool(spread.any()):  # the usual block: no copies of its rows
            return pursue(y, tol, flood, screened, tents_follow=True)
        solution = unpursued(y, self._held_rows(y), xp)
        basis = xp.zeros(len(y), dtype=xp.uint8)
        sparse = xp.flatnonzero(~spread)
        if len(sparse):
            found, basis[sparse] = pursue(
                y[sparse], tol[sparse], flood[sparse], screened[sparse], tents_follow=True
            )
            solution = replace_rows(solution, found, sparse, xp)
        return solution, basis

    def _spread(self, y: Any, flood: Any, xp: Any) -> Any:
        """Rows whose light is spread over far more cells than a sparse support holds: their
        sparse pursuit is skipped, and the global part's pursuit (on the measurements less
        the tents' light) finds their direct cells.

        (1ᵀt)² / ‖t‖² is how many cells a row t ≥ 0 spreads over (its participation ratio):
        1 for one cell, n for even light. The flood-lit value is 1ᵀt, and ±1 rows see ‖t‖²
        as ‖y‖² / k, plus the noise's σ², which only makes a row look less spread.
        """
        energy = xp.sum(y.astype(xp.float64) ** 2, axis=1) / y.shape[1]
        cells = flood.astype(xp.float64) ** 2 / xp.maximum(energy, 1e-300)
        return cells > SPREAD * self.rule.sparsity

    def __getstate__(self) -> dict:
        return {**self.__dict__, "_on_device": None}  # a GPU copy stays where it was made

    def solve(
        self, y: np.ndarray, tol: np.ndarray, flood: np.ndarray | None, noise: np.ndarray
    ) -> BlockOutput:
        xp = array_module(self.array_device)
        if self._on_device is None:
            self._on_device = self._device_arrays(xp)
        atoms, totals, seen, atoms_seen, tents_screened = self._on_device

        def pursue(
            y: Any, tol: Any, flood: Any, screened: Any = None, tents_follow: bool = False
        ) -> tuple[Any, Any]:
            return solve_in_bases(
                atoms,
                totals,
                y,
                tol,
                flood,
                self.layout,
                self.rule,
                self.pool,
                self.held_back,
                xp,
                screened,
                tents_follow,
            )

        y, tol = xp.asarray(y), xp.asarray(tol)
        flood = None if flood is None else xp.asarray(flood)
        if seen is None or flood is None:  # no flood-lit values: sparse rows only
            solution, basis = pursue(y, tol, flood)
            weights = xp.zeros((len(y), 0), dtype=xp.float32)
        else:
            screened = atoms[0].correlate(y)  # kept: the second pursuit's is derived from it
            solution, basis = self._first_pursuit(pursue, y, tol, flood, screened, xp)
            solution, basis, weights = fit_global(
                solution,
                basis,
                y,
                tol,
                flood,
                xp.asarray(noise),
                pursue,
                atoms,
                totals,
                seen,
                atoms_seen,
                (screened, tents_screened),
                self._held_rows(y),
                xp,
            )
        fields = ("cells", "values", "size", "iterations", "stopped", "error")
        return BlockOutput(
            *(to_host(getattr(solution, name)) for name in fields), to_host(basis), to_host(weights)
        )
