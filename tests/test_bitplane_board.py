"""Bit-plane scans through the virtual board over its pty: the real firmware streaming a reading
per plane edge in batches, the host proving which plane each belongs to."""

import h5py
import numpy as np
import pytest

from dualpix.acquisition.scan import ScanPlan, scan_single_pixel
from dualpix.display.spec import open_projector
from dualpix.errors import DualpixError
from dualpix.hardware.sensors import open_sensor
from dualpix_sim.board import VirtualBoard, make_model

PLAN = ScanPlan((8, 8), 120, seed=4, validation=4)
PLANES = "offscreen?bitplanes=24&clock=60"
TRIGGERED = "trigger=rising&integration_us=400&samples=4"


def _data(path) -> dict:
    names = ("dark", "flood", "positive", "negative", "validation/positive", "validation/negative")
    with h5py.File(path, "r") as handle:
        return {name: handle[name][()] for name in names}


@pytest.fixture(scope="module")
def frames_reference(tmp_path_factory):
    """The same plan frame by frame through a virtual board (MEASURE per half, noise off)."""
    path = tmp_path_factory.mktemp("reference") / "frames.h5"
    with VirtualBoard("camera", make_model("off")[0]) as board:
        scan_single_pixel(PLAN, f"serial://{board.path}", "offscreen", path, progress=False)
    return _data(path)


@pytest.mark.parametrize(
    "faults",
    [
        None,
        "flip@3,drop@5,stall@7:0.4,reset@9,lose@11,dup@12",
        "extra-edge@4",
        "extra-edge@4,replay@0",  # the restart after the extra edge: a count a frame ahead
        "extra-edge@4,replay@0,burst@0",  # ... and its first edge missed: no batch at its head
        "lose@0",  # the dark reading's batch: shown again, and counted
    ],
)
def test_a_bitplane_board_scan_equals_the_frame_by_frame_one(tmp_path, frames_reference, faults):
    with VirtualBoard("camera", make_model("off")[0], faults=faults) as board:
        summary = scan_single_pixel(
            PLAN, f"serial://{board.path}?{TRIGGERED}", PLANES, tmp_path / "b.h5", progress=False
        )
        left = board.faults.faults
    got = _data(tmp_path / "b.h5")
    for name, want in frames_reference.items():
        np.testing.assert_array_equal(got[name], want, err_msg=name)
    assert (summary.measured, summary.validated) == (120, 4)
    if faults:
        assert left == [], "every fault fired"
        # a fault costs its frame a second showing (one that hits a batch of a frame already
        # going round again costs nothing more); the dark frame's counts too (lose@0)
        assert summary.loop.remeasured >= 1
    # without faults a busy machine can still lose a frame's edges to a late poll: that frame
    # is shown again (the data above stay identical), so no count is asserted then


def test_plane_readings_that_would_overrun_the_plane_and_a_host_trigger_are_refused(tmp_path):
    with VirtualBoard("camera") as board, open_projector(PLANES) as projector:
        projector.place((8, 8))
        url = f"serial://{board.path}?trigger=rising&integration_us=700"
        with pytest.raises(DualpixError, match=r"do not fit a DLP plane of 694 us"):
            open_sensor(url, projector)
    with VirtualBoard("camera") as board:
        with pytest.raises(DualpixError, match="add trigger=rising"):
            scan_single_pixel(
                PLAN, f"serial://{board.path}", PLANES, tmp_path / "h.h5", progress=False
            )


def _board_scan(tmp_path, name, noise, **timing):
    plan = ScanPlan((8, 8), 24, seed=4)
    with VirtualBoard("camera", make_model(noise)[0], **timing) as board:
        url = f"serial://{board.path}?{TRIGGERED}"
        scan_single_pixel(plan, url, PLANES, tmp_path / name, progress=False)
    with h5py.File(tmp_path / name, "r") as handle:
        return handle["positive"][()]


def test_the_virtual_boards_plane_exposure_sets_the_photons_and_must_fit_the_plane(tmp_path):
    # a plane's level is its light whatever the exposure; its shot noise follows the photons
    # the exposure gathers: 100 of 694 us gives several times the noise of the whole period
    clean = _board_scan(tmp_path, "off.h5", "off", exposure_us=100, dark_us=50)
    np.testing.assert_array_equal(clean, _board_scan(tmp_path, "o.h5", "off"))
    short = _board_scan(tmp_path, "short.h5", "realistic", exposure_us=100, dark_us=50)
    whole = _board_scan(tmp_path, "whole.h5", "realistic")
    assert np.std(short - clean) > 1.5 * np.std(whole - clean)
    with VirtualBoard("camera", exposure_us=700) as board, open_projector(PLANES) as projector:
        projector.place((8, 8))
        with pytest.raises(DualpixError, match="cannot see screen"):
            open_sensor(f"serial://{board.path}?{TRIGGERED}", projector)
        assert "do not fit the plane period of 694.4 us" in board.adc.problem
