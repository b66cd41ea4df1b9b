"""Bit-plane scans: halves packed 1..24 to a video frame, each read at its plane's trigger edge,
stored exactly as a frame-by-frame scan stores them."""

import json
import os
import signal
import subprocess
import sys
import time

import h5py
import numpy as np
import pytest
from test_scan_resume import _completed

from dualpix.acquisition.scan import ScanPlan, scan_single_pixel
from dualpix.cli.command import main
from dualpix.display.spec import open_projector
from dualpix.errors import DualpixError
from dualpix_sim.display import PlaneTiming
from dualpix_sim.photodiode import PhotodiodeModel

PLAN = ScanPlan((8, 8), 40, seed=2, validation=3)


def datasets(path) -> dict:
    found = {}

    def take(name, item) -> None:
        if isinstance(item, h5py.Dataset):
            found[name] = item[()]

    with h5py.File(path, "r") as handle:
        handle.visititems(take)
    return found


def assert_same_data(path, reference) -> None:
    got, want = datasets(path), datasets(reference)
    assert got.keys() == want.keys() and {"positive", "negative", "dark", "flood"} <= got.keys()
    for name in want:
        np.testing.assert_array_equal(got[name], want[name], err_msg=name)


@pytest.mark.parametrize("planes", [24, 7])
@pytest.mark.parametrize("sensor", ["sim://?scene=camera", "camera://sim?scene=card&camera=16x16"])
def test_a_bitplane_scan_stores_what_the_frame_by_frame_scan_stores(tmp_path, planes, sensor):
    scan_single_pixel(PLAN, sensor, "offscreen", tmp_path / "f.h5", progress=False)
    packed = scan_single_pixel(
        PLAN, sensor, f"offscreen?bitplanes={planes}", tmp_path / "b.h5", progress=False
    )
    assert (packed.measured, packed.validated, packed.loop.remeasured) == (40, 3, 0)
    assert_same_data(tmp_path / "b.h5", tmp_path / "f.h5")
    # dark, flood, then 80 halves and the 6 held-out ones in frames of `planes`
    assert packed.frames.frames == 2 + -(-80 // planes) + -(-6 // planes)
    with h5py.File(tmp_path / "b.h5", "r") as handle, h5py.File(tmp_path / "f.h5", "r") as plain:
        assert handle.attrs["projector_mode"] in ("bitplanes", b"bitplanes")
        assert handle.attrs["bitplanes"] == planes
        assert plain.attrs["projector_mode"] in ("frames", b"frames")


def test_a_plane_collects_its_exposures_share_of_the_photons_at_the_same_level():
    assert PlaneTiming(60, 24).photon_share == pytest.approx(1 / 24)
    assert PlaneTiming(60, 24, dark_us=347.2).exposure == pytest.approx(1 / 2880, rel=1e-3)
    model = PhotodiodeModel(photons=20000.0)
    rng = np.random.default_rng(5)
    frame = model.reading(np.full(40000, 0.5), 0.0, rng)
    plane = model.reading(np.full(40000, 0.5), 0.0, rng, exposure=1 / 24)
    assert frame.mean() == pytest.approx(0.5, rel=1e-3)
    assert plane.mean() == pytest.approx(0.5, rel=1e-3)
    assert plane.var() / frame.var() == pytest.approx(24, rel=0.05)


def test_noisy_plane_readings_have_the_shot_noise_of_their_exposure(tmp_path):
    sensor = "sim://?scene=camera&noise=realistic&photons=20000&read=0"
    plan = ScanPlan((8, 8), 200, seed=1)
    for spec, name in (("offscreen", "f.h5"), ("offscreen?bitplanes=24", "b.h5")):
        scan_single_pixel(plan, sensor, spec, tmp_path / name, progress=False)
    sums = {}
    for name in ("f.h5", "b.h5"):
        data = datasets(tmp_path / name)
        sums[name] = data["positive"] + data["negative"]  # the flood's light, every pattern
    assert sums["b.h5"].mean() == pytest.approx(sums["f.h5"].mean(), rel=2e-3)
    assert sums["b.h5"].var() / sums["f.h5"].var() == pytest.approx(24, rel=0.35)


def test_clock_paces_offscreen_frames():
    with open_projector("offscreen:16x16?bitplanes=24&clock=100") as projector:
        projector.place((4, 4))
        started = time.perf_counter()
        for _ in range(11):
            projector.show_planes([np.ones((4, 4), np.uint8)])
        assert time.perf_counter() - started >= 0.09
        # every frame is shown on a tick of the 100 Hz clock, never two on one tick (a busy
        # machine may make the host late for a tick: then the frame waits for the next one)
        stats = projector.timer.stats()
        ticks = stats.mean_interval_ms * (stats.frames - 1) / 10.0  # first to last present
        assert ticks >= 10 - 1e-6 and ticks == pytest.approx(round(ticks), abs=1e-6)


@pytest.mark.parametrize(
    ("sensor", "spec", "options", "expected"),
    [
        ("sim://?latency=5", "offscreen?bitplanes=24", {}, "trigger edges: fps, latency"),
        ("sim://?exposure_us=600&dark_us=200", "offscreen?bitplanes=24", {}, "do not fit"),
        ("sim://?exposure_us=600", "offscreen", {}, "needs a bit-plane projector"),
        ("sim://", "offscreen?bitplanes=24", {"repeats": 2}, "--repeats and --wait"),
        ("sim://", "offscreen?bitplanes=24", {"wait": 0.01}, "--repeats and --wait"),
    ],
)
def test_what_a_bitplane_scan_cannot_do_is_one_line(tmp_path, sensor, spec, options, expected):
    with pytest.raises(DualpixError, match=expected) as error:
        scan_single_pixel(PLAN, sensor, spec, tmp_path / "x.h5", progress=False, **options)
    assert "\n" not in str(error.value)
    assert not (tmp_path / "x.h5").exists()


def test_a_sensor_that_cannot_read_planes_and_a_transport_scan_are_refused(tmp_path, capsys):
    folder = ["--sensor", f"camera://folder/{tmp_path}", "--size", "8", "--patterns", "4"]
    argv = ["scan", "single-pixel", *folder, "--projector", "offscreen?bitplanes=24"]
    assert main([*argv, "--out", str(tmp_path / "s.h5")]) == 2
    assert "cannot read bit planes" in capsys.readouterr().err
    argv = ["scan", "transport", "--camera", "camera://sim?camera=16x16", "--size", "8"]
    argv += ["--patterns", "4", "--projector", "offscreen?bitplanes=24"]
    assert main([*argv, "--out", str(tmp_path / "t.h5")]) == 2
    assert "is for single-pixel scans" in capsys.readouterr().err


def _run(argv, capsys) -> dict:
    assert main([*argv, "--json"]) == 0
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


def test_a_killed_bitplane_scan_resumes_to_the_uninterrupted_one(tmp_path, capsys):
    sensor = "sim://?scene=camera&noise=realistic&seed=3"
    plan = ["--size", "8", "--patterns", "300", "--validation", "10", "--seed", "2"]
    projector = "offscreen?bitplanes=7&clock=120"  # 300 patterns: 86 frames, about 0.7 s
    whole = tmp_path / "whole.h5"
    scan = ["scan", "single-pixel", "--sensor", sensor, *plan, "--projector"]
    _run([*scan, projector, "--out", str(whole)], capsys)
    path = tmp_path / "killed.h5"
    child = subprocess.Popen(
        [sys.executable, "-m", "dualpix", *scan, projector, "--out", str(path), "--quiet"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    deadline = time.monotonic() + 60
    while _completed(path) < 64:
        assert child.poll() is None, child.communicate()
        assert time.monotonic() < deadline, "the scan never wrote its first batch"
        time.sleep(0.01)
    os.kill(child.pid, signal.SIGKILL)
    child.wait()
    done = _completed(path)
    assert 64 <= done < 300
    report = _run(["scan", "single-pixel", "--out", str(path), "--resume"], capsys)
    assert report["resumed_from"] == done and report["measured"] == 300
    assert_same_data(path, whole)
    other = ["scan", "single-pixel", "--out", str(path), "--resume", "--projector", "offscreen"]
    assert main(other) == 2
    assert "scanned with bitplanes" in capsys.readouterr().err


def test_the_host_packs_the_bits_in_the_order_the_simulated_dlp_shows_them():
    from dualpix.display.bitplanes import PLANE_BITS
    from dualpix_sim.display import DLP_ORDER

    assert PLANE_BITS == DLP_ORDER


def test_calibrate_refuses_a_bitplane_projector_in_one_line(capsys):
    argv = ["calibrate", "--sensor", "sim://", "--projector", "offscreen?bitplanes=24"]
    assert main([*argv, "--flashes", "1"]) == 2
    err = capsys.readouterr().err
    assert "calibrate times whole frames" in err and len(err.strip().splitlines()) == 1


def test_a_bitplane_scan_through_the_window_equals_its_frame_by_frame_scan(on_xvfb, tmp_path):
    sensor = "sim://?scene=camera"
    scan_single_pixel(PLAN, sensor, "window:0", tmp_path / "f.h5", progress=False)
    packed = "window:0?bitplanes=24&clock=60"
    scan_single_pixel(PLAN, sensor, packed, tmp_path / "b.h5", progress=False)
    assert_same_data(tmp_path / "b.h5", tmp_path / "f.h5")
