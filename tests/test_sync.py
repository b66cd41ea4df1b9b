"""Software synchronisation: the virtual display's latency, calibrated, then waited out."""

import json

import h5py
import numpy as np
import pytest

from dualpix.acquisition.calibrate import calibrate
from dualpix.cli.command import main
from dualpix.errors import DualpixError
from dualpix_sim.display import DisplayModel, VirtualDisplay

LATE = "sim://?scene=camera&latency=25&jitter=5&settle=10"


def test_virtual_display_shows_the_previous_frame_until_latency_then_ramps():
    now = [0.0]
    display = VirtualDisplay(DisplayModel(latency=20, settle=10), clock=lambda: now[0])
    assert display.observe(1, 0.0, 4.0) == 0.0  # nothing was shown before: black
    now[0] = 0.05
    assert display.observe(1, 0.0, 4.0) == 4.0
    now[0] = 1.0
    assert display.observe(2, 1.0, 8.0) == 4.0  # too early: still the first frame
    now[0] = 1.025
    assert display.observe(2, 1.0, 8.0) == pytest.approx(6.0)  # half way up its ramp
    now[0] = 1.031
    assert display.observe(2, 1.0, 8.0) == 8.0


def test_calibrate_measures_latency_and_settle_of_the_virtual_display(capsys):
    assert main(["calibrate", "--sensor", LATE, "--flashes", "3", "--window", "160", "--json"]) == 0
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    # timed on the wall clock and read off on the late side of each crossing: a busy machine
    # adds its scheduling delay and the gaps between its readings (measured up to 46 ms of
    # latency at load 5, more at load 8), never takes any away; the true settle is 8 ms (10 to
    # 90 % of a 10 ms ramp)
    assert 24 <= report["latency_ms"] <= 160 and 5 <= report["settle_ms"] <= 80
    assert report["wait_ms"] >= report["latency_ms"] + report["settle_ms"]
    with pytest.raises(DualpixError, match="did not brighten"):
        calibrate("sim://?scene=camera&gain=0", "offscreen", (8, 8), flashes=1, window_ms=20)


def test_waiting_the_calibrated_latency_gives_the_exact_readings(tmp_path, capsys):
    plan = ["scan", "single-pixel", "--size", "8", "--patterns", "12", "--quiet", "--json"]
    exact, early, waited = (tmp_path / name for name in ("exact.h5", "early.h5", "waited.h5"))
    assert main([*plan, "--sensor", "sim://?scene=camera", "--out", str(exact)]) == 0
    assert main([*plan, "--sensor", LATE, "--out", str(early)]) == 0
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert report["warnings"][0].startswith("flood: ") and "raise --wait" in report["warnings"][0]
    assert main([*plan, "--sensor", LATE, "--wait", "45", "--out", str(waited)]) == 0
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert report["suspect"] == 0 and report["warnings"] == []
    with h5py.File(exact) as a, h5py.File(waited) as b:
        for name in ("positive", "negative", "dark", "flood"):
            np.testing.assert_array_equal(a[name][()], b[name][()])
        assert b.attrs["wait_ms"] == 45.0
