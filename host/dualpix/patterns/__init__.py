"""Pattern sets: the families' ±1 rows, their packing and 0/1 halves, and placement on a
projector frame.

A pattern set is fully determined by its family and parameters (``PatternSet``), so a scan can
be re-planned, but files store the packed patterns themselves because the file, not the
parameters, is the truth. The names below are the package's interface; each lives in one small
module.
"""

from dualpix.patterns.bernoulli import bernoulli_signs
from dualpix.patterns.families import DEFAULT_SHARE, FAMILIES, PatternSet
from dualpix.patterns.grid import MAX_GRID_CELLS, MAX_GRID_SIDE, grid_problem
from dualpix.patterns.packing import halves, pack_signs, unpack_signs
from dualpix.patterns.placement import Placement
from dualpix.patterns.walsh import ORDERS, fwht

__all__ = [
    "DEFAULT_SHARE",
    "FAMILIES",
    "MAX_GRID_CELLS",
    "MAX_GRID_SIDE",
    "ORDERS",
    "PatternSet",
    "Placement",
    "bernoulli_signs",
    "fwht",
    "grid_problem",
    "halves",
    "pack_signs",
    "unpack_signs",
]
