"""The offscreen projector renders with moderngl on EGL exactly what the placement maths says."""

import numpy as np
import pytest

from dualpix.errors import DualpixError
from dualpix.patterns import bernoulli_signs, halves
from dualpix.projector import AUTO_CELL, open_projector


@pytest.mark.parametrize(
    ("spec", "grid"), [("offscreen:300x200", (16, 32)), ("offscreen", (24, 10))]
)
def test_rendered_frames_equal_nearest_neighbour_placement(spec, grid):
    with open_projector(spec) as projector:
        placement = projector.place(grid)
        for row in bernoulli_signs(1, grid, 3):
            for half in halves(row, grid):
                projector.show(half)
                frame = projector.read_frame()
                np.testing.assert_array_equal(frame, placement.upscale(half).astype(np.float32))


def test_auto_frame_is_fitted_to_the_grid_and_fixed_frames_centre_it():
    with open_projector("offscreen") as projector:
        placement = projector.place((20, 30))
        assert placement.frame_shape == (20 * AUTO_CELL, 30 * AUTO_CELL)
        assert placement.region == (0, 0, 30 * AUTO_CELL, 20 * AUTO_CELL)
    with open_projector("offscreen:100x50") as projector:
        assert projector.place((10, 10)).region == (25, 0, 50, 50)


def test_explicit_region_and_blank_frame():
    with open_projector("offscreen:64x48") as projector:
        placement = projector.place((4, 4), (3, 5, 29, 28))
        assert (placement.x, placement.y, placement.cell) == (3, 5, 7)
        projector.show(np.eye(4, dtype=np.uint8))
        frame = projector.read_frame()
        assert frame[5:12, 3:10].min() == 1.0 and frame[5:12, 10:17].max() == 0.0
        assert frame.sum() == 4 * 49
        projector.blank()
        assert projector.read_frame().max() == 0.0


def test_misuse_and_bad_specs_are_reported():
    with open_projector("offscreen:32x32") as projector:
        with pytest.raises(DualpixError, match="call place"):
            projector.show(np.zeros((4, 4), np.uint8))
        projector.place((4, 4))
        with pytest.raises(DualpixError, match="does not match"):
            projector.show(np.zeros((5, 4), np.uint8))
        with pytest.raises(DualpixError, match="does not fit"):
            projector.place((64, 64))
    for spec in ("window:0x", "offscreen:0x10", "beamer"):
        with pytest.raises(DualpixError):
            open_projector(spec)
