"""Where the pattern grid lands on the projector frame, in whole pattern pixels."""

from dataclasses import dataclass

import numpy as np

from dualpix.errors import DualpixError


@dataclass(frozen=True)
class Placement:
    """Where the pattern grid lands on the projector: a region of whole "pattern pixels".

    ``cell`` is the side of one pattern pixel in projector pixels (an integer, as in the paper);
    ``x, y`` the top-left corner of the region in projector pixels (y downwards).
    """

    frame_shape: tuple[int, int]
    grid_shape: tuple[int, int]
    x: int
    y: int
    cell: int

    @property
    def region(self) -> tuple[int, int, int, int]:
        """The bounding region as (x, y, width, height) in projector pixels."""
        gh, gw = self.grid_shape
        return self.x, self.y, gw * self.cell, gh * self.cell

    def __post_init__(self) -> None:
        fh, fw = self.frame_shape
        x, y, rw, rh = self.region
        if self.cell < 1 or x < 0 or y < 0 or x + rw > fw or y + rh > fh:
            raise DualpixError(
                f"pattern region {rw}x{rh}+{x}+{y} does not fit the {fw}x{fh} projector frame; "
                "choose a smaller --size or a larger projector"
            )

    @classmethod
    def centred(cls, frame_shape: tuple[int, int], grid_shape: tuple[int, int]) -> "Placement":
        """The largest whole-pixel cell that fits, with the region centred on the frame."""
        return cls.within(frame_shape, grid_shape, (0, 0, frame_shape[1], frame_shape[0]))

    @classmethod
    def within(
        cls,
        frame_shape: tuple[int, int],
        grid_shape: tuple[int, int],
        bounds: tuple[int, int, int, int],
    ) -> "Placement":
        """The largest whole-pixel cell that fits ``bounds`` (x, y, width, height in projector
        pixels), the grid centred in it: how ``--region`` chooses the pattern-pixel size."""
        fh, fw = frame_shape
        gh, gw = grid_shape
        bx, by, bw, bh = bounds
        cell = min(bh // gh, bw // gw)
        if cell < 1:
            raise DualpixError(
                f"a {gw}x{gh} pattern grid does not fit the {bw}x{bh} region of the {fw}x{fh} "
                "projector frame; choose a smaller --size or a larger projector or --region"
            )
        return cls(
            frame_shape, grid_shape, bx + (bw - gw * cell) // 2, by + (bh - gh * cell) // 2, cell
        )

    def upscale(self, grid: np.ndarray) -> np.ndarray:
        """The whole projector frame with ``grid`` drawn into the region by nearest neighbour."""
        frame = np.zeros(self.frame_shape, dtype=np.asarray(grid).dtype)
        x, y, rw, rh = self.region
        frame[y : y + rh, x : x + rw] = np.kron(grid, np.ones((self.cell, self.cell), grid.dtype))
        return frame

    def cell_means(self, frame: np.ndarray) -> np.ndarray:
        """Average a projector-resolution image over each pattern pixel (the grid's view of it)."""
        x, y, rw, rh = self.region
        gh, gw = self.grid_shape
        region = np.asarray(frame, dtype=np.float64)[y : y + rh, x : x + rw]
        return region.reshape(gh, self.cell, gw, self.cell).mean(axis=(1, 3))
