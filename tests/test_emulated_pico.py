"""The firmware on its real target: stock MicroPython v1.26.1 (rp2, RPI_PICO) on an RP2040
emulated by rp2040js, its USB CDC on a pty, measuring the virtual screen like the virtual board.

The emulator runs at a fraction of real time, so every scenario is small and the host's
timeouts are generous. Skipped, with the reason, where Node or rp2040js is missing;
``.ci/run`` installs both.
"""

import contextlib
import json
import os
import select
import subprocess
import sys
import time
import tty
from pathlib import Path

import h5py
import numpy as np
import pytest

from dualpix.acquisition import scan as scan_module
from dualpix.acquisition.scan import ScanPlan, scan_single_pixel
from dualpix.cli.command import main
from dualpix.errors import DualpixError
from dualpix.hardware import pico_image
from dualpix.hardware.board import Board, BoardSettings
from dualpix.hardware.links import SerialLink
from dualpix.io.acquisition_file import read_acquisition
from dualpix_sim.board import VirtualBoard, make_model, read_first_line
from dualpix_sim.emulated_pico import ADC_VREF, EmulatedPico, board_label, missing_reason
from dualpix_sim.screen import new_screen_name

MISSING = missing_reason()
pytestmark = pytest.mark.skipif(MISSING is not None, reason=f"emulated Pico: {MISSING}")

SCENE = "ascent"
PLAN = ScanPlan((8, 8), 16, seed=4)
DATASETS = ("dark", "flood", "positive", "negative")
SETTINGS = "integration_us=1000&samples=4"
RETRIES = 60
PATIENT = f"{SETTINGS}&timeout_ms=500&retries={RETRIES}"
"""Connecting at enumeration: HELLO is tried for 30 s, until the firmware has booted (2 to 8 s
after launch here, more on a loaded machine)."""
PLANES = "offscreen?bitplanes=5&clock=40"
"""A DLP's 5 planes per 40 Hz frame: 5 ms planes in the chip's time (an odd count splits
patterns between frames)."""
CHECKLIST_PLANES = "offscreen?bitplanes=24&clock=60"
CHECKLIST_SETTINGS = "settle_us=100&integration_us=300&samples=8"
"""The first bit-plane scan of docs/hardware.md: a DLP's 24 planes at 60 Hz, 694 us each,
the window inside each."""
WAIT_S = 90.0
PICO_CODES = 4096
ADS_CODES = 32768
ADS_RANGE_V = 2.048
MAIN_CALL = "    main()\n"
MAIN_PY = Path(__file__).parents[1] / "device" / "dualpix_device" / "main.py"


def _main_with(tmp_path, options: str):
    """The repository's main.py with ``main(options)``: how a user sets board options."""
    source = MAIN_PY.read_text()
    assert MAIN_CALL in source
    path = tmp_path / "main.py"
    path.write_text(source.replace(MAIN_CALL, f"    main({options})\n"))
    return path


def _start(main=None, label=True, link=None, source=False, **options) -> EmulatedPico:
    """An emulated Pico booting the firmware (with ``main``), started; its pty once USB
    enumerated is ``.path``."""
    screen = new_screen_name()
    files = pico_image.firmware_files(main=main, compiled=not source)
    uf2 = pico_image.firmware_uf2(files, board_label(screen) if label else None)
    pico = EmulatedPico(uf2, SCENE, screen=screen, link=link, **options)
    pico.start()
    return pico


@pytest.fixture
def picos():
    """Start emulated Picos; each is stopped (its Node process ended) after the test."""
    started = []

    def start(**options):
        started.append(_start(**options))
        return started[-1]

    yield start
    for pico in started:
        pico.stop()


@pytest.fixture(scope="module")
def virtual(tmp_path_factory):
    """The same scan through the virtual board (noise off, 16-bit ADC), and its ADC step."""
    path = tmp_path_factory.mktemp("virtual") / "virtual.h5"
    model, seed = make_model("off", 0)
    with VirtualBoard(SCENE, model, seed) as board:
        scan_single_pixel(
            PLAN, f"serial://{board.path}?{SETTINGS}", "offscreen", path, progress=False
        )
        step = board.adc.scale
    return path, step


@pytest.fixture(scope="module")
def at_enumeration(tmp_path_factory):
    """A scan started the moment the Pico's USB enumerated, and the sensor it used. The
    firmware is in as source files, as ``mpremote cp`` puts it: MicroPython compiles them at
    boot, so the host's HELLOs arrive while main.py is still importing."""
    folder = tmp_path_factory.mktemp("enumeration")
    sensors = []
    real = scan_module.open_sensor

    def capture(url, screen):
        sensors.append(real(url, screen))
        return sensors[-1]

    pico = _start(link=folder / "port", source=True)
    scan_module.open_sensor = capture
    try:
        path = folder / "pico.h5"
        summary = scan_single_pixel(
            PLAN, f"serial://{folder / 'port'}?{PATIENT}", "offscreen", path, progress=False
        )
    finally:
        scan_module.open_sensor = real
        pico.stop()
    return path, summary, sensors[0], pico


def _read(path, name):
    with h5py.File(path) as handle:
        return handle[name][()]


def test_a_scan_opened_at_usb_enumeration_connects_and_completes(at_enumeration):
    path, summary, sensor, pico = at_enumeration
    assert summary.measured == PLAN.count
    # its first HELLO went out while MicroPython was still booting, and went unanswered; a
    # HELLO (0x03 in its frame) reaching main.py before Ctrl-C was off would have killed it
    assert sensor.stats.timeouts >= 1
    assert sensor.stats.reconnects == 0 and pico.boots == 1 and pico.resets == 0
    # the booting firmware then answered every HELLO it had been sent: late answers, not reboots
    assert sensor.stats.late >= 1 and sensor.stats.reboots == 0
    attrs = read_acquisition(path).attrs
    assert attrs["sensor_adc_bits"] == 12
    assert attrs["sensor_board"].startswith("dualpix Raspberry Pi Pico with RP2040 screen=")


def _codes_to_virtual(codes, step):
    """Pico ADC codes in the virtual board's units: full scale (step x 2**16) is ADC_VREF."""
    return codes * (step * 2**16 / PICO_CODES)


def test_measurements_see_the_scene_as_the_virtual_board_does(at_enumeration, virtual):
    reference, step = virtual
    path = at_enumeration[0]
    for name in DATASETS:
        want = _read(reference, name)
        got = _codes_to_virtual(_read(path, name), step)
        # both ADCs round the same voltage: within half a 12-bit step plus half a 16-bit one
        np.testing.assert_allclose(got, want, rtol=0, atol=(step * 16 + step) / 2, err_msg=name)
    assert np.ptp(_read(path, "positive")) > 100  # codes: the scene, not a constant


def test_triggered_stream_measures_each_frame_at_its_sync_pulse(picos, tmp_path, virtual):
    reference, step = virtual
    pico = picos()
    url = f"serial://{pico.path}?{PATIENT}&trigger=rising"
    scan_single_pixel(PLAN, url, "offscreen", tmp_path / "triggered.h5", progress=False)
    for name in DATASETS:
        got = _codes_to_virtual(_read(tmp_path / "triggered.h5", name), step)
        want = _read(reference, name)
        np.testing.assert_allclose(got, want, rtol=0, atol=(step * 16 + step) / 2, err_msg=name)


@pytest.mark.parametrize(
    ("projector", "settings"),
    [(PLANES, SETTINGS), (CHECKLIST_PLANES, CHECKLIST_SETTINGS)],
    ids=["5-at-40Hz", "checklist-24-at-60Hz"],
)
def test_a_bitplane_scan_reads_each_plane_at_its_trigger_as_the_virtual_board_does(
    picos, tmp_path, virtual, projector, settings
):
    step = virtual[1]  # the virtual board's ADC step, planes or not
    model, seed = make_model("off", 0)
    triggered = f"{settings}&trigger=rising"
    with VirtualBoard(SCENE, model, seed) as board:
        url = f"serial://{board.path}?{triggered}"
        scan_single_pixel(PLAN, url, projector, tmp_path / "virtual.h5", progress=False)
    pico = picos()
    url = f"serial://{pico.path}?{triggered}&timeout_ms=2000&retries=30"
    summary = scan_single_pixel(PLAN, url, projector, tmp_path / "pico.h5", progress=False)
    assert summary.measured == PLAN.count
    attrs = read_acquisition(tmp_path / "pico.h5").attrs
    planes = int(projector.split("bitplanes=")[1].split("&")[0])
    assert (attrs["projector_mode"], attrs["bitplanes"]) == ("bitplanes", planes)
    for name in DATASETS:
        got = _codes_to_virtual(_read(tmp_path / "pico.h5", name), step)
        want = _read(tmp_path / "virtual.h5", name)
        # a reading lost or taken at another plane's edge would be another pattern's value
        np.testing.assert_allclose(got, want, rtol=0, atol=(step * 16 + step) / 2, err_msg=name)
    assert np.ptp(_read(tmp_path / "pico.h5", "positive")) > 100


def _wait(condition, what):
    deadline = time.monotonic() + WAIT_S
    while not condition():
        assert time.monotonic() < deadline, what
        time.sleep(0.05)


def test_watchdog_reset_mid_scan_then_resume_gives_the_same_file(
    picos, tmp_path, at_enumeration, capsys
):
    # the 21st measurement's first conversion never ends: the firmware hangs there, 500 ms
    # later its watchdog resets the chip, the port goes away, and the host (told not to wait
    # for it) stops the scan
    main_py = _main_with(tmp_path, "watchdog_ms=500")
    pico = picos(main=main_py, link=tmp_path / "port", hang_adc=20 * 4 + 1)
    url = f"serial://{tmp_path / 'port'}?{PATIENT}&reconnect_s=0"
    path = tmp_path / "reset.h5"
    with pytest.raises(DualpixError, match=r"went away .* keeps the patterns measured so far"):
        scan_single_pixel(PLAN, url, "offscreen", path, progress=False)
    with h5py.File(path) as handle:
        assert 0 < handle.attrs["completed"] < PLAN.count
    _wait(lambda: pico.resets == 1 and pico.boots == 2, f"no reset: {pico.last_log()}")
    argv = ["scan", "single-pixel", "--sensor", f"serial://{tmp_path / 'port'}?{PATIENT}"]
    assert main([*argv, "--out", str(path), "--resume", "--json", "--quiet"]) == 0
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert 0 < report["resumed_from"] < PLAN.count + 1
    for name in (*DATASETS, "patterns"):
        np.testing.assert_array_equal(_read(path, name), _read(at_enumeration[0], name), name)


def _talk(fd, send: bytes, until: bytes, timeout=WAIT_S) -> bytes:
    """Send ``send`` (again every second) until ``until`` comes back; what came."""
    got = b""
    deadline = time.monotonic() + timeout
    last = 0.0
    while until not in got:
        assert time.monotonic() < deadline, got
        if send and time.monotonic() - last > 1.0:
            os.write(fd, send)
            last = time.monotonic()
        ready, _, _ = select.select([fd], [], [], 0.1)
        if ready:
            got += os.read(fd, 4096)
    return got


def _node_children(pid: int) -> list[int]:
    """The Node processes ``pid`` started (Linux /proc)."""
    children = Path(f"/proc/{pid}/task/{pid}/children")
    found = []
    for child in children.read_text().split() if children.exists() else []:
        with contextlib.suppress(OSError):
            if Path(f"/proc/{child}/comm").read_text().strip() == "node":
                found.append(int(child))
    return found


def test_sim_serve_in_safe_mode_leaves_the_repl_with_ctrl_c_back(tmp_path):
    link = tmp_path / "port"
    command = [sys.executable, "-m", "dualpix", "sim", "serve", "--board", "rp2040"]
    process = subprocess.Popen(
        [*command, "--safe-mode", "--link", str(link)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        start_new_session=True,
    )
    try:
        path = read_first_line(process.stdout, WAIT_S)  # printed when USB enumerates
        assert path.startswith("/dev/pts/") and os.readlink(link) == path
        node = _node_children(process.pid)
        assert len(node) == 1
        fd = os.open(path, os.O_RDWR | os.O_NOCTTY)
        try:
            tty.setraw(fd)
            _talk(fd, b"\r", b">>> ")
            assert b"42" in _talk(fd, b"print(6 * 7)\r", b"42")
            _talk(fd, b"while True: pass\r\r", b"...", timeout=10)  # stuck in a loop now
            assert b"KeyboardInterrupt" in _talk(fd, b"\x03", b"KeyboardInterrupt")
        finally:
            os.close(fd)
    finally:
        process.terminate()
        process.wait(WAIT_S)
        process.stdout.close()
        process.stderr.close()
    assert process.returncode == 0 and not link.exists()
    _wait(lambda: not Path(f"/proc/{node[0]}").exists(), "Node outlived dualpix sim serve")


def test_ads1115_on_i2c0_measures_the_scene(picos, tmp_path, virtual):
    reference, step = virtual
    pico = picos(main=_main_with(tmp_path, 'sensor="ads1115"'))
    url = f"serial://{pico.path}?{PATIENT}"
    scan_single_pixel(PLAN, url, "offscreen", tmp_path / "ads.h5", progress=False)
    with h5py.File(tmp_path / "ads.h5") as handle:
        assert handle.attrs["sensor_adc_bits"] == 15
    per_code = (step * 2**16 / ADC_VREF) * ADS_RANGE_V / ADS_CODES  # virtual units per code
    for name in DATASETS:
        want = np.minimum(_read(reference, name) / per_code, ADS_CODES - 1)
        got = _read(tmp_path / "ads.h5", name)
        # the ADS1115's half code plus the virtual board's half 16-bit step (0.4 codes)
        np.testing.assert_allclose(got, want, rtol=0, atol=1.0, err_msg=name)
    assert _read(tmp_path / "ads.h5", "flood") == ADS_CODES - 1  # 2.64 V: past its 2.048 V


def test_the_uf2_from_dualpix_firmware_boots_to_the_firmware(tmp_path, capsys):
    out = tmp_path / "dualpix-pico.uf2"
    assert main(["firmware", "uf2", "--out", str(out), "--json"]) == 0
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert sorted(os.listdir(tmp_path)) == ["dualpix-pico.uf2"]  # written under a temporary name
    assert report["bytes"] == out.stat().st_size
    with EmulatedPico(out) as pico:
        board = Board(SerialLink(pico.path), BoardSettings(timeout=0.5, retries=RETRIES))
        try:
            board.connect()
            assert board.info["name"] == "dualpix Raspberry Pi Pico with RP2040"
            assert board.info["adc_bits"] == 12
        finally:
            board.close()


def test_an_image_the_harness_cannot_load_stops_it_with_the_reason():
    with pytest.raises(RuntimeError, match="block 0 is not a UF2 block"):
        EmulatedPico(b"\x00" * 512).start()
