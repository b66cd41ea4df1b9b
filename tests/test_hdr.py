"""Exposure bracketing: takes at several exposures merged per pixel, saturation handled."""

import numpy as np
import pytest

from dualpix.cameras import open_camera
from dualpix.errors import DualpixError
from dualpix.projector import open_projector

CAMERA = "camera://sim?camera=16x16&bits=12"


def test_bracketing_recovers_pixels_that_one_long_exposure_saturates():
    with open_projector("offscreen") as projector:
        projector.place((8, 8))
        projector.show(np.ones((8, 8), np.uint8))
        plain = open_camera(CAMERA, projector)
        truth = plain.measure(0, "flood")
        long = open_camera(CAMERA, projector)
        long.set_exposure(4.0)
        assert (long.measure(0, "flood") >= long.saturation_level).any()
        hdr = open_camera(CAMERA + "&exposures=4,1", projector)
        merged = hdr.measure(0, "flood")
        assert hdr.exposures == [1.0, 4.0] and hdr.saturated_pixels == 0
        step = plain.full_scale / 2**12
        np.testing.assert_allclose(merged, truth, atol=step)
        assert hdr.describe()["exposures"] == "1,4"


@pytest.mark.parametrize("value", ["4", "1,x", "1,1", "0,2"])
def test_bad_exposure_lists_are_refused(value):
    with open_projector("offscreen") as projector:
        projector.place((8, 8))
        with pytest.raises(DualpixError, match="exposures="):
            open_camera(f"{CAMERA}&exposures={value}", projector)
