"""The pattern grid: the largest one a projector can show, and why a grid cannot be scanned."""

MAX_GRID_SIDE = 8192
"""the largest pattern grid side: the largest projector frame the offscreen projector draws"""
MAX_GRID_CELLS = 3840 * 2160
"""the most cells a grid may have: the pixels of a 4K UHD DMD, the largest projector made"""


def grid_problem(shape: tuple[int, int]) -> str | None:
    """Why a pattern grid of ``shape`` (h, w) cannot be scanned, or None if it can."""
    h, w = shape
    if h < 1 or w < 1:
        return f"pattern grid {w}x{h} must have positive sides"
    if max(h, w) > MAX_GRID_SIDE:
        return f"pattern grid {w}x{h} has a side over {MAX_GRID_SIDE} (the largest frame)"
    if h * w > MAX_GRID_CELLS:
        return (
            f"pattern grid {w}x{h} has {h * w:,} cells, more than a 4K projector's "
            f"{MAX_GRID_CELLS:,}"
        )
    return None
