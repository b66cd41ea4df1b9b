"""The virtual board: the real firmware on a pty, measuring what the offscreen projector shows;
serial scans against sim:// scans, and every fault the link can have.

Boards run in a thread of the test process (fast to start) except where the subprocess itself
is under test (``dualpix sim serve``).
"""

import os
import re
from pathlib import Path

import h5py
import numpy as np
import pytest

from dualpix.acquisition import scan as scan_module
from dualpix.acquisition.scan import ScanPlan, scan_single_pixel
from dualpix.display.spec import open_projector
from dualpix.errors import DualpixError
from dualpix.hardware.board import BoardSettings
from dualpix.hardware.board_sensor import BoardSensor
from dualpix.hardware.links import SerialLink
from dualpix.io.acquisition_file import read_acquisition
from dualpix_device import protocol as P
from dualpix_sim.board import VirtualBoard, make_model
from dualpix_sim.faults import (
    ANSWER_FAULTS,
    REQUEST_FAULTS,
    TRIGGER_FAULTS,
    FaultPlan,
    FaultSpecError,
)
from dualpix_sim.screen import ScreenPublisher, ScreenReader, new_screen_name

GRID = (12, 12)
PLAN = ScanPlan(GRID, 24, seed=4, validation=2)
SCENE = "ascent"
NOISE_SEED = 3
FAST = "timeout_ms=100&retries=4&reconnect_s=3&integration_us=0&samples=2"
DATASETS = ("dark", "flood", "positive", "negative", "validation/positive", "validation/negative")
SUBPROCESS_TIMEOUT_S = 30


@pytest.fixture(scope="module")
def sim_reference(tmp_path_factory):
    """The sim:// scan every serial scan here must reproduce (12-bit ADC, realistic noise)."""
    path = tmp_path_factory.mktemp("reference") / "sim.h5"
    url = f"sim://?scene={SCENE}&noise=realistic&seed={NOISE_SEED}"
    scan_single_pixel(PLAN, url, "offscreen", path, progress=False)
    return path


@pytest.fixture
def board(tmp_path):
    """Start a virtual board (realistic noise) with faults; always stopped afterwards."""
    started = []

    def start(faults=None, link=True, **options):
        noise = options.pop("noise", "realistic")
        model, seed = make_model(noise, NOISE_SEED, options.pop("bits", None))
        board = VirtualBoard(
            SCENE, model, seed, link=tmp_path / "port" if link else None, faults=faults, **options
        )
        started.append(board)
        board.start()
        return board

    yield start
    for board in started:
        board.stop()


@pytest.fixture
def captured(monkeypatch):
    """The sensors the scan engine opens, recording every accepted measurement."""
    sensors = []
    real = scan_module.open_sensor

    def capture(url, screen):
        sensor = real(url, screen)
        sensor.record = True
        sensors.append(sensor)
        return sensor

    monkeypatch.setattr(scan_module, "open_sensor", capture)
    return sensors


def _port(board) -> str:
    return board.link_path or board.path


def _serial_scan(board, path, options=FAST):
    url = f"serial://{_port(board)}?{options}"
    return scan_single_pixel(PLAN, url, "offscreen", path, progress=False)


def _assert_same_file(path, reference, upto=None):
    with h5py.File(path) as got, h5py.File(reference) as want:
        for name in DATASETS if upto is None else DATASETS[:4]:
            a, b = got[name][()], want[name][()]
            if upto is not None and name in ("positive", "negative"):
                a, b = a[:upto], b[:upto]
            np.testing.assert_array_equal(a, b, err_msg=name)


def _expected_order(plan=PLAN):
    order = [(0, "dark"), (0, "flood")]
    for i in range(plan.count + plan.validation):
        order += [(i, "positive"), (i, "negative")]
    return order


def _assert_exactly_once(sensor, upto=None):
    """Every frame accepted once, in order, each with a fresh sequence number."""
    order = _expected_order()
    got = [(pattern, half) for pattern, half, _ in sensor.accepted]
    assert got == (order if upto is None else order[:upto])
    seqs = [seq for _, _, seq in sensor.accepted]
    assert seqs == sorted(set(seqs))


# -- measuring for real ----------------------------------------------------------------------


def test_serial_scan_equals_sim_scan_bit_for_bit(board, tmp_path, sim_reference, captured):
    vb = board(record=True)
    summary = _serial_scan(vb, tmp_path / "serial.h5", "timeout_ms=2000&integration_us=0")
    assert summary.measured == PLAN.count and summary.validated == PLAN.validation
    _assert_same_file(tmp_path / "serial.h5", sim_reference)
    acquisition = read_acquisition(tmp_path / "serial.h5")
    assert acquisition.attrs["sensor_kind"] == "dualpix-board"
    assert acquisition.attrs["sensor_adc_bits"] == 12
    # the board measured each frame as shown: dark is frame 1, flood 2, then two per pattern
    frames = [(tag, half, frame) for tag, half, frame, _ in vb.adc.log]
    assert frames[:4] == [(0, P.HALF_DARK, 1), (0, P.HALF_FLOOD, 2), (0, 0, 3), (0, 1, 4)]
    assert [f for _, _, f in frames] == list(range(1, 2 * (PLAN.count + PLAN.validation) + 3))
    assert vb.adc.stale == 0
    _assert_exactly_once(captured[0])
    assert captured[0].stats.retries == 0


def test_noise_free_board_agrees_with_sim_within_its_16_bit_step(board, tmp_path):
    vb = board(noise="off")
    _serial_scan(vb, tmp_path / "serial.h5")
    sim = f"sim://?scene={SCENE}"
    scan_single_pixel(PLAN, sim, "offscreen", tmp_path / "sim.h5", progress=False)
    with h5py.File(tmp_path / "serial.h5") as got, h5py.File(tmp_path / "sim.h5") as want:
        step = 1.25 * want["flood"][()] / 2**16  # full scale 1.25 x the flood reading
        for name in DATASETS:
            np.testing.assert_allclose(got[name][()], want[name][()], rtol=0, atol=step / 2 + 1e-6)


def test_info_names_the_screen_and_the_scale_once_it_is_published(board):
    vb = board(link=False)
    with open_projector("offscreen") as projector:
        projector.place(GRID)
        sensor = BoardSensor(SerialLink(vb.path), projector, BoardSettings(samples=1))
        words = sensor.describe()["board"].split()
        assert words[0] == "dualpix-sim" and words[1] == f"screen={vb.screen}"
        assert float(words[2].removeprefix("scale=")) == sensor.scale == vb.adc.scale
        sensor.close()
        assert projector.publish is None
    other = board(link=False)
    assert other.screen != vb.screen  # boards never share a screen


def test_virtual_board_needs_a_projector_that_publishes(board):
    vb = board(link=False)

    class Window:  # a projector without the publish hook
        placement = object()

    with pytest.raises(DualpixError, match="use --projector offscreen"):
        BoardSensor(SerialLink(vb.path), Window(), BoardSettings())


# -- faults ----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("faults", "counter"),
    [
        ("flip@5,flip-in@9", "bad_frames"),
        ("drop@5,drop-in@9,lose@12,lose-in@15", "timeouts"),
        ("dup@6", "duplicates"),
        ("late@7", "late"),
        ("stall@8:0.35", "late"),
        ("reset@9", "reboots"),
    ],
)
def test_faults_are_survived_and_every_pattern_is_measured_exactly_once(
    board, tmp_path, sim_reference, captured, faults, counter
):
    vb = board(faults)
    summary = _serial_scan(vb, tmp_path / "scan.h5")
    assert summary.measured == PLAN.count
    assert not vb.faults, "every planned fault fired"
    _assert_same_file(tmp_path / "scan.h5", sim_reference)
    (sensor,) = captured
    _assert_exactly_once(sensor)
    assert getattr(sensor.stats, counter) >= 1


def test_port_vanishing_and_coming_back_is_reconnected(board, tmp_path, sim_reference, captured):
    vb = board("vanish@9:0.3")
    _serial_scan(vb, tmp_path / "scan.h5")
    _assert_same_file(tmp_path / "scan.h5", sim_reference)
    (sensor,) = captured
    _assert_exactly_once(sensor)
    assert sensor.stats.reconnects == 1 and vb.boots == 2
    assert os.readlink(vb.link_path) == vb.path


def test_stalled_board_stops_the_scan_with_a_clear_error_and_a_partial_file(
    board, tmp_path, sim_reference, captured
):
    vb = board("stall@8:30")  # MEASURE 8 is pattern 3's positive half
    with pytest.raises(DualpixError) as error:
        _serial_scan(vb, tmp_path / "scan.h5", FAST.replace("retries=4", "retries=2"))
    message = str(error.value)
    assert message.startswith(f"serial://{vb.link_path}: no valid answer to MEASURE of pattern 3")
    assert "a scan file keeps the patterns measured so far" in message
    acquisition = read_acquisition(tmp_path / "scan.h5")
    assert acquisition.completed == 3
    _assert_same_file(tmp_path / "scan.h5", sim_reference, upto=3)
    _assert_exactly_once(captured[0], upto=8)


def test_port_that_never_comes_back_stops_the_scan(board, tmp_path, captured):
    vb = board("vanish@6:30")
    options = FAST.replace("reconnect_s=3", "reconnect_s=0.3")
    with pytest.raises(DualpixError, match=r"went away .* did not come back within 0.3 s"):
        _serial_scan(vb, tmp_path / "scan.h5", options)
    assert read_acquisition(tmp_path / "scan.h5").completed == 2


def test_fault_plan_syntax():
    plan = FaultPlan.parse("flip@1, late@2:0.5,stall@3")
    assert [(f.kind, f.at, f.seconds) for f in plan.faults] == [
        ("flip", 1, 0.0), ("late", 2, 0.5), ("stall", 3, 1.0),
    ]  # fmt: skip
    for bad in ("melt@1", "flip", "flip@x", "flip@1:2", "late@-1"):
        with pytest.raises(FaultSpecError):
            FaultPlan.parse(bad)


def test_docs_fault_table_lists_every_fault():
    doc = (Path(__file__).parents[1] / "docs" / "links.md").read_text(encoding="utf-8")
    table = doc.split("| fault |", 1)[1].split("\n\n", 1)[0]
    documented = set(re.findall(r"`([a-z-]+)@N", table))
    assert documented == set(REQUEST_FAULTS + ANSWER_FAULTS + TRIGGER_FAULTS)


def test_screen_follows_hosts_that_close_or_are_killed():
    from dualpix.patterns import Placement

    placement = Placement((8, 12), (4, 6), x=0, y=0, cell=2)
    reader = ScreenReader(new_screen_name())
    assert not reader.refresh() and reader.read() is None
    first = ScreenPublisher(reader.name, placement)
    try:
        assert reader.refresh() and reader.geometry.region == (0, 0, 12, 8)
        frame = np.arange(96, dtype=np.float32).reshape(8, 12) / 96
        first.write(frame, 7)
        number, seen = reader.read()
        assert number == 7 and np.array_equal(seen, frame)
        assert not reader.refresh()
        first.close()
        assert reader.refresh() and reader.geometry is None and reader.read() is None
        # a host killed without closing: its name is removed, a new host takes it over
        second = ScreenPublisher(reader.name, placement)
        assert reader.refresh()
        second._shm.unlink()  # what the killed host's resource tracker does
        third = ScreenPublisher(reader.name, Placement((4, 6), (4, 6), x=0, y=0, cell=1))
        third.write(np.ones((4, 6), np.float32), 1)
        assert reader.refresh() and reader.geometry.frame_shape == (4, 6)
        assert reader.read()[0] == 1
        second._shm.close()
        second._shm = None
        third.close()
    finally:
        reader.close()


def test_one_board_serves_one_scan_after_another(board, tmp_path, sim_reference):
    vb = board()
    other = ScanPlan((6, 10), 5, seed=1)
    url = f"serial://{_port(vb)}?{FAST}"
    scan_single_pixel(other, url, "offscreen", tmp_path / "first.h5", progress=False)
    _serial_scan(vb, tmp_path / "second.h5")
    _assert_same_file(tmp_path / "second.h5", sim_reference)
