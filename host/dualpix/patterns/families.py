"""Pattern sets: a family name and its parameters, from which any block of rows is regenerated.

The scan plan, the acquisition file, the projector and the solvers share one ``PatternSet``: the
plan makes one, the writer stores its packed rows and its parameters, the reader rebuilds it from
the file's attributes, and the solvers ask it for the fast operator's row indices. Families:

- ``bernoulli``: every cell ±1 at random, row i from its own generator keyed by (seed, i).
- ``hadamard``: 2-D Walsh-Hadamard rows in ``sequency`` or ``cake-cutting`` order, the all-ones
  row left out (the flood measurement gives it). Grid sides must be powers of two.
- ``hadamard-scrambled``: rows of H_N (N the next power of two at or above the cell count)
  under a seeded permutation of cells, a seeded random choice of rows: random-like, fast to
  apply, any grid.
- ``hadamard-vd``: variable density, the lowest ``share`` of the rows in order, then seeded
  random rows among the rest. Grid sides must be powers of two.
"""

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from dualpix.errors import DualpixError
from dualpix.patterns.bernoulli import bernoulli_signs
from dualpix.patterns.packing import pack_signs
from dualpix.patterns.walsh import (
    ORDERS,
    hadamard_entries,
    is_power_of_two,
    next_power_of_two,
    ordered_rows,
)

FAMILIES = ("bernoulli", "hadamard", "hadamard-scrambled", "hadamard-vd")
ORDERED = ("hadamard", "hadamard-vd")
"""families whose rows follow an order of the grid's own 2-D Walsh-Hadamard patterns"""
DEFAULT_SHARE = 0.9
"""hadamard-vd: the part of the rows that are the lowest in order (under TV a share of 0.9 is
within 0.1 dB of the lowest rows alone at 1-10 %, 0.5 loses about 1 dB: docs/performance.md)"""
BLOCK_ROWS = 256
"""rows made at once when a set is written or checked block by block"""

_ROW_STREAM, _CELL_STREAM = 1, 2
"""keys of the seeded generators of the Hadamard families (rows chosen, cells permuted)"""


@dataclass(frozen=True)
class PatternSet:
    """Rows ``start .. start+count-1`` of a family's pattern set on a grid ``shape`` (h, w).

    Frozen and small: rows are made on demand, a block at a time (``signs``, ``packed_blocks``),
    so a scan of any size never holds its k x n set unless asked. For ``hadamard-vd`` the
    lowest rows are the first round(share · total) of the set, ``total`` being the scan's
    planned count (default start + count), so a slice of the first rows (a partial scan) is
    the same rows as the whole.
    """

    family: str
    shape: tuple[int, int]
    count: int
    seed: int = 0
    start: int = 0
    order: str = "sequency"
    share: float = DEFAULT_SHARE
    total: int | None = None
    """``hadamard-vd``: the rows the share applies to; None for the other families"""

    def __post_init__(self) -> None:
        object.__setattr__(self, "shape", (int(self.shape[0]), int(self.shape[1])))
        if self.family != "hadamard-vd":
            object.__setattr__(self, "total", None)
        elif self.total is None:
            object.__setattr__(self, "total", self.start + self.count)
        problem = self.problem()
        if problem is not None:
            raise DualpixError(problem)

    def problem(self) -> str | None:
        """Why these parameters make no pattern set, or None."""
        h, w = self.shape
        if self.family not in FAMILIES:
            return f"unknown pattern family {self.family!r}; choose one of {', '.join(FAMILIES)}"
        if self.count < 0 or self.start < 0:
            return f"pattern rows {self.start}+{self.count} must not be negative"
        if not (0 <= self.seed < 2**63):
            return f"pattern seed {self.seed} must be a non-negative integer"
        if self.order not in ORDERS:
            return f"unknown pattern order {self.order!r}; choose {' or '.join(ORDERS)}"
        if not (0.0 <= self.share <= 1.0):
            return f"hadamard-vd share {self.share} must be between 0 and 1"
        if self.family == "bernoulli":
            return None
        if self.family in ORDERED and not (is_power_of_two(h) and is_power_of_two(w)):
            return (
                f"{self.family} patterns need grid sides that are powers of two, not {w}x{h}; "
                "choose a size such as 64 or 128x64, or --pattern-family hadamard-scrambled"
            )
        available = self.length - 1  # every row of H_N but the all-ones one
        needed = max(self.start + self.count, self.total or 0)
        if needed > available:
            return (
                f"a {w}x{h} grid has {available} {self.family} patterns (the all-ones row is "
                f"the flood), not {needed}; measure fewer"
            )
        if self.total is not None and self.start + self.count > self.total:
            return f"rows {self.start}+{self.count} run past the set's {self.total}"
        return None

    @property
    def cells(self) -> int:
        return self.shape[0] * self.shape[1]

    @property
    def length(self) -> int:
        """N: the order of the Hadamard matrix the rows come from (0 for Bernoulli)."""
        if self.family == "bernoulli":
            return 0
        return next_power_of_two(self.cells)

    @property
    def is_hadamard(self) -> bool:
        return self.family != "bernoulli"

    @property
    def packed_width(self) -> int:
        """Bytes per packed row."""
        return (self.cells + 7) // 8

    # --- the rows ------------------------------------------------------------------------------

    @cached_property
    def hadamard_rows(self) -> np.ndarray:
        """Natural-order rows of H_N of this slice (k,) int64: what the fast operator selects."""
        if not self.is_hadamard:
            raise DualpixError("Bernoulli patterns are not rows of a Hadamard matrix")
        stop = self.start + self.count
        if self.family == "hadamard-scrambled":
            return self._row_choice(np.arange(1, self.length))[self.start : stop]
        ordered = ordered_rows(self.shape, self.order)[1:]
        if self.family == "hadamard":
            return ordered[self.start : stop]
        low = round(self.share * self.total)
        rest = self._row_choice(ordered[low:])
        return np.concatenate([ordered[:low], rest])[self.start : stop]

    @cached_property
    def cell_positions(self) -> np.ndarray:
        """Column of H_N under each cell (n,) int64: a seeded permutation's first n entries for
        ``hadamard-scrambled``, the cell's own index otherwise."""
        if self.family != "hadamard-scrambled":
            return np.arange(self.cells, dtype=np.int64)
        rng = np.random.default_rng([self.seed, _CELL_STREAM])
        return rng.permutation(self.length)[: self.cells].astype(np.int64)

    def _row_choice(self, candidates: np.ndarray) -> np.ndarray:
        rng = np.random.default_rng([self.seed, _ROW_STREAM])
        return rng.permutation(candidates).astype(np.int64)

    def signs(self, first: int = 0, size: int | None = None) -> np.ndarray:
        """Rows ``first .. first+size-1`` of this slice (all by default), int8 ±1 (size, n)."""
        size = self.count - first if size is None else size
        if first < 0 or size < 0 or first + size > self.count:
            raise DualpixError(f"rows {first}+{size} are outside this set of {self.count} patterns")
        if self.family == "bernoulli":
            return bernoulli_signs(self.seed, self.shape, size, self.start + first)
        rows = self.hadamard_rows[first : first + size]
        return hadamard_entries(rows, self.cell_positions)

    def packed_blocks(self, rows: int = BLOCK_ROWS):
        """The rows packed (:func:`pack_signs`), ``rows`` at a time."""
        for first in range(0, self.count, rows):
            yield pack_signs(self.signs(first, min(rows, self.count - first)))

    def with_rows(self, start: int, count: int) -> "PatternSet":
        """The same family and parameters, rows ``start .. start+count-1``."""
        return PatternSet(
            self.family, self.shape, count, self.seed, start, self.order, self.share, self.total
        )

    # --- file attributes -----------------------------------------------------------------------

    def attributes(self) -> dict:
        """What a file records so any reader can regenerate the rows (docs/formats.md)."""
        attrs: dict = {"pattern_kind": self.family, "seed": int(self.seed)}
        if self.family in ORDERED:
            attrs["pattern_order"] = self.order
        if self.family == "hadamard-vd":
            attrs["pattern_share"] = float(self.share)
        return attrs

    @classmethod
    def from_attributes(
        cls, attrs: dict, shape: tuple[int, int], count: int, start: int = 0
    ) -> "PatternSet":
        """The set a file's root attributes describe; a one-line error if they describe none."""
        kind = _text(attrs.get("pattern_kind"))
        if kind not in FAMILIES:
            raise DualpixError(f"pattern_kind is {kind!r}; known kinds are {', '.join(FAMILIES)}")
        seed = attrs.get("seed")
        if not isinstance(seed, (int, np.integer)) or isinstance(seed, bool):
            raise DualpixError(f"seed is {_shown(seed)!r}, not an integer")
        options: dict = {}
        if kind in ORDERED:
            order = _text(attrs.get("pattern_order"))
            if order not in ORDERS:
                raise DualpixError(
                    f"pattern_order is {order!r}; known orders are {', '.join(ORDERS)}"
                )
            options["order"] = order
        if kind == "hadamard-vd":
            share = attrs.get("pattern_share")
            if not isinstance(share, (float, np.floating)) or not np.isfinite(share):
                raise DualpixError(f"pattern_share is {_shown(share)!r}, not a number in [0, 1]")
            options["share"] = float(share)
        return cls(kind, shape, count, int(seed), start, **options)


def _shown(value):
    """A value as a message shows it: numpy scalars as the Python numbers they hold."""
    return value.item() if isinstance(value, np.generic) else value


def _text(value) -> str | None:
    value = value.decode() if isinstance(value, bytes) else value
    if isinstance(value, np.ndarray) and value.shape == ():
        value = value.item()
        value = value.decode() if isinstance(value, bytes) else value
    return value if isinstance(value, str) else None
