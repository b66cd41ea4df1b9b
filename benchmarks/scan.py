"""Scan engine speed: what the host adds per frame, through each projector and sensor path.

Rows, all on the same machine in one run:

- ``bare loop``: show and measure each half with nothing else (the baseline: projector and
  simulated sensor alone);
- ``engine offscreen``: the same frames through ``scan_single_pixel`` (store, checks, progress
  logic, signal handling), in its steady state (set-up cancels between a short and a long scan);
  the difference per frame is what the engine adds;
- ``engine window (Xvfb)``: the same through the window projector on an Xvfb screen;
- ``engine window, 60 Hz clock``: paced by a simulated 60 Hz display clock (Xvfb has no
  vsync): 30 pattern pairs per second is the ceiling, with no frame dropped (a frame counts
  as shown at its tick, however late the host wakes from the sleep that stands for vsync);
- ``engine virtual board (pty)``: the real firmware on a pty as the sensor (``dualpix sim serve``).

Bit-plane rows (issue 14), a 128x128 grid with the simulated 60 Hz video clock, each mode beside
the other in the same run:

- patterns per second and wall time of a scan at 40 % (6,554 patterns): frame by frame (30
  pairs per second; timed on a 300-pattern scan, the whole one projected from its rate: it
  would take 3.6 minutes) beside ``bitplanes=24`` (the whole scan), through ``sim://`` and
  through the virtual board over its pty;
- the virtual board's streaming path at a 200 Hz clock, 4,800 plane edges a second (a 32x32
  grid, 6,000 patterns, so that drawing the frames costs the host little; a 125 Hz clock would
  cap the whole scan's rate at 3,000 readings a second less its start), with and without
  link faults (flips, drops, a stall, a reset, a lost and a duplicated batch): the files must be
  identical;
- the PSNR (default solver) a 10-second scan reaches with ``noise=realistic&photons=20000``
  and with the default photons: 300 patterns frame by frame beside 7,200 bit-plane patterns.

Prints a table, then one JSON line. Targets: the engine adds under 1 ms per frame; bit planes
through sim:// under 12 s, through the virtual board under 20 s; 3,000 readings/s with nothing
lost; a 10-second bit-plane scan at most 12.5 s and at least 29 dB at photons=20000.
``--bitplanes`` runs the bit-plane rows alone, ``--link`` the streaming path's two rows (with the
CPU each side spends per reading).
"""

import argparse
import json
import os
import resource
import select
import shutil
import subprocess
import sys
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path

import h5py
import numpy as np

from dualpix.acquisition.scan import ScanPlan, scan_single_pixel
from dualpix.display.spec import open_projector
from dualpix.hardware.sensors import open_sensor
from dualpix.io.acquisition_file import read_acquisition
from dualpix.patterns import bernoulli_signs, halves
from dualpix.reconstruction.metrics import psnr
from dualpix.reconstruction.single_pixel import reconstruct_single_pixel

GRID = (32, 32)
PATTERNS = 300
PACED_PATTERNS = 300
SENSOR = "sim://?scene=camera&noise=realistic"


@contextmanager
def xvfb():
    """A 320x240 Xvfb screen as DISPLAY (llvmpipe draws every pixel on the CPU)."""
    if shutil.which("Xvfb") is None:
        sys.exit("benchmarks/scan.py needs Xvfb (Debian: apt-get install xvfb)")
    read, write = os.pipe()
    server = subprocess.Popen(
        ["Xvfb", "-displayfd", str(write), "-screen", "0", "320x240x24", "-nolisten", "tcp"],
        pass_fds=(write,),
        stderr=subprocess.DEVNULL,
    )
    os.close(write)
    select.select([read], [], [], 20)
    os.environ["DISPLAY"] = ":" + os.read(read, 64).decode().strip()
    try:
        yield
    finally:
        server.terminate()
        server.wait(10)


@contextmanager
def virtual_board(noise: str = "realistic", faults: str | None = None):
    """``dualpix sim serve`` in its own process; yields its serial URL."""
    command = [sys.executable, "-m", "dualpix", "sim", "serve", "--noise", noise]
    board = subprocess.Popen(
        command + (["--faults", faults] if faults else []), stdout=subprocess.PIPE, text=True
    )
    try:
        yield "serial://" + board.stdout.readline().strip()
    finally:
        board.terminate()
        board.wait(10)


def bare_loop(spec: str, patterns: int) -> dict:
    """Show and measure every half with nothing around it."""
    signs = bernoulli_signs(0, GRID, patterns)
    with open_projector(spec) as projector:
        projector.place(GRID)
        sensor = open_sensor(SENSOR, projector)
        wall, cpu = time.perf_counter(), time.process_time()
        for i, row in enumerate(signs):
            for half, grid in zip(("positive", "negative"), halves(row, GRID), strict=True):
                projector.show(grid)
                sensor.measure(i, half)
        return _figures(patterns, time.perf_counter() - wall, time.process_time() - cpu, 0)


def engine(spec: str, url: str, patterns: int, folder: Path) -> dict:
    """The engine's steady state: a scan of a tenth as many patterns is taken from the whole
    one, so what both do once (open the projector and sensor, dark, flood, create the file)
    cancels, as the bare loop leaves it out."""
    short = _scan(spec, url, patterns // 10, folder)
    whole = _scan(spec, url, patterns, folder)
    wall, cpu = (b - a for a, b in zip(short[:2], whole[:2], strict=True))
    return _figures(patterns - patterns // 10, wall, cpu, whole[2])


def _scan(spec: str, url: str, patterns: int, folder: Path) -> tuple[float, float, int]:
    """(wall s, CPU s, dropped frames) of one whole scan."""
    out = folder / f"scan-{len(list(folder.iterdir()))}.h5"
    wall, cpu = time.perf_counter(), time.process_time()
    summary = scan_single_pixel(ScanPlan(GRID, patterns, seed=0), url, spec, out, progress=False)
    assert summary.measured == patterns
    return time.perf_counter() - wall, time.process_time() - cpu, summary.frames.dropped


def _figures(patterns: int, wall: float, cpu: float, dropped: int) -> dict:
    frames = 2 * patterns
    return {
        "patterns_per_s": round(patterns / wall, 1),
        "ms_per_frame": round(1e3 * wall / frames, 3),
        "cpu_ms_per_frame": round(1e3 * cpu / frames, 3),
        "dropped": dropped,
    }


BIG = (128, 128)
FULL = ScanPlan.from_ratio(BIG, 0.4, seed=0)
"""6,554 patterns, 13,108 halves"""
PLANES = "offscreen?bitplanes=24&clock=60"
FRAMES = "offscreen?clock=60"
TRIGGERED = "trigger=rising&integration_us=400&samples=4"
"""a reading inside a 694 us plane (24 at 60 Hz)"""
TRIGGERED_FAST = "trigger=rising&integration_us=100&samples=2"
"""inside a 208 us plane (24 at 200 Hz: 4,800 readings a second)"""
TEN_SECONDS = {"frames": 300, "bitplanes": 7200}
"""patterns a 60 Hz projector shows in 10 s: 30 pairs a second, or 24 halves a frame"""
FAULTS = "flip@40,drop@80,stall@120:0.3,reset@160,lose@200,dup@240"
FAST = "offscreen?bitplanes=24&clock=200"
LINK_PLAN = ScanPlan((32, 32), 6000, seed=0)
LINK = "32x32, bitplanes=24 @200 Hz, board"


def _timed(plan: ScanPlan, url: str, spec: str, out: Path) -> dict:
    started = time.perf_counter()
    summary = scan_single_pixel(plan, url, spec, out, progress=False)
    wall = time.perf_counter() - started
    assert summary.measured == plan.count
    return {
        "patterns": plan.count,
        "patterns_per_s": round(plan.count / wall, 1),
        "wall_s": round(wall, 2),
        "readings_per_s": round(2 * plan.count / wall, 1),
        "remeasured": summary.loop.remeasured,
        "dropped": summary.frames.dropped,
    }


def _projected(row: dict) -> dict:
    """A short frame-by-frame scan's rate, carried to the whole plan."""
    return {**row, "wall_s": round(FULL.count / row["patterns_per_s"], 1), "projected": True}


def _psnr(path: Path) -> float:
    with h5py.File(path, "r") as handle:
        truth = handle["ground_truth/image"][()]
    image = reconstruct_single_pixel(read_acquisition(path)).image
    return round(psnr(image, truth), 2)


def _same_measurements(a: Path, b: Path) -> bool:
    names = ("dark", "flood", "positive", "negative")
    with h5py.File(a, "r") as first, h5py.File(b, "r") as second:
        return all(np.array_equal(first[n][()], second[n][()]) for n in names)


def _link_row(folder: Path, name: str, faults: str | None) -> dict:
    """One scan through the board's streaming path, with the CPU each side spent per reading
    (the host's process, and the board's, a child waited for when it stops)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    host = time.process_time()
    with virtual_board("off", faults) as url:
        row = _timed(LINK_PLAN, f"{url}?{TRIGGERED_FAST}", FAST, folder / name)
    host = time.process_time() - host
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    board = (after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime)
    readings = 2 * LINK_PLAN.count
    row["host_cpu_us_per_reading"] = round(1e6 * host / readings, 1)
    row["board_cpu_us_per_reading"] = round(1e6 * board / readings, 1)
    row["load"] = [round(x, 2) for x in os.getloadavg()]
    return row


def link_rows(folder: Path) -> dict:
    """The streaming path at 4,800 edges a second, without and with link faults."""
    rows = {LINK: _link_row(folder, "v1.h5", None)}
    faulty = _link_row(folder, "v2.h5", FAULTS)
    faulty["identical_to_fault_free"] = _same_measurements(folder / "v1.h5", folder / "v2.h5")
    rows[f"{LINK}, faults"] = faulty
    return rows


def print_link(rows: dict) -> None:
    print(f"{'path':38} {'readings/s':>11} {'again':>6} {'host CPU us':>12} {'board CPU us':>13}")
    for name, row in rows.items():
        if "host_cpu_us_per_reading" in row:
            print(
                f"{name:38} {row['readings_per_s']:>11.1f} {row['remeasured']:>6} "
                f"{row['host_cpu_us_per_reading']:>12.1f} {row['board_cpu_us_per_reading']:>13.1f}"
            )
    print("  CPU us: per reading, the host's process and the virtual board's (load at the end of")
    print(f"  each row: {', '.join(str(row['load']) for row in rows.values() if 'load' in row)})")
    faulty = rows[f"{LINK}, faults"]
    print(
        f"with faults ({FAULTS}): identical to the fault-free scan: "
        f"{faulty['identical_to_fault_free']}"
    )


def bitplane_rows(folder: Path) -> tuple[dict, dict]:
    """Speed rows and the 10-second quality rows, each mode beside the other."""
    rows: dict[str, dict] = {}
    short = ScanPlan(BIG, TEN_SECONDS["frames"], seed=0)
    sim = "sim://?scene=camera"
    rows["frames, sim://"] = _projected(_timed(short, sim, FRAMES, folder / "f.h5"))
    rows["bitplanes=24, sim://"] = _timed(FULL, sim, PLANES, folder / "b.h5")
    with virtual_board("off") as url:
        rows["frames, virtual board"] = _projected(_timed(short, url, FRAMES, folder / "vf.h5"))
        board = f"{url}?{TRIGGERED}"
        rows["bitplanes=24, virtual board"] = _timed(FULL, board, PLANES, folder / "vb.h5")
    rows.update(link_rows(folder))
    quality: dict[str, dict] = {}
    for photons in ("photons=20000", "default photons"):
        url = "sim://?scene=camera&noise=realistic" + (f"&{photons}" if "=" in photons else "")
        for mode, spec in (("frames", FRAMES), ("bitplanes", PLANES)):
            plan = ScanPlan(BIG, TEN_SECONDS[mode], seed=0)
            out = folder / f"q-{mode}-{len(quality)}.h5"
            row = _timed(plan, url, spec, out)
            quality[f"{mode}, {photons}"] = {**row, "psnr_db": _psnr(out)}
    return rows, quality


def print_bitplanes(rows: dict, quality: dict) -> None:
    print(f"\n{BIG[1]}x{BIG[0]} at 40 % ({FULL.count} patterns), simulated 60 Hz video clock")
    print(f"{'path':38} {'patterns/s':>11} {'wall s':>8} {'readings/s':>11} {'again':>6}")
    for name, row in rows.items():
        wall = f"{row['wall_s']:.1f}" + ("*" if row.get("projected") else "")
        print(
            f"{name:38} {row['patterns_per_s']:>11.1f} {wall:>8} "
            f"{row['readings_per_s']:>11.1f} {row['remeasured']:>6}"
        )
    print("* projected from a 300-pattern scan; again: video frames measured again; the 32x32")
    print("  rows scan 6,000 patterns (12,000 plane readings) through the board's streaming path")
    print_link(rows)
    print("\n10-second scans of `camera`, default solver")
    print(f"{'scan':34} {'patterns':>9} {'wall s':>8} {'PSNR dB':>8}")
    for name, row in quality.items():
        print(f"{name:34} {row['patterns']:>9} {row['wall_s']:>8.1f} {row['psnr_db']:>8.2f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--bitplanes", action="store_true", help="the bit-plane rows alone")
    parser.add_argument("--link", action="store_true", help="the streaming path's rows alone")
    args = parser.parse_args()
    if args.link:
        start = [round(x, 2) for x in os.getloadavg()]
        with tempfile.TemporaryDirectory() as folder:
            rows = link_rows(Path(folder))
        print(f"load average at the start {start}")
        print_link(rows)
        print(json.dumps({"benchmark": "scan", "link": rows, "load_start": start}))
        return
    if args.bitplanes:
        with tempfile.TemporaryDirectory() as folder:
            rows, quality = bitplane_rows(Path(folder))
        print_bitplanes(rows, quality)
        print(json.dumps({"benchmark": "scan", "bitplanes": rows, "ten_seconds": quality}))
        return
    rows = {}
    with tempfile.TemporaryDirectory() as folder, xvfb():
        folder = Path(folder)
        _scan("offscreen", SENSOR, 20, folder)  # warm up: imports, EGL, shader compiles
        rows["bare loop offscreen"] = bare_loop("offscreen", PATTERNS)
        rows["engine offscreen"] = engine("offscreen", SENSOR, PATTERNS, folder)
        rows["bare loop window (Xvfb)"] = bare_loop("window:0", PATTERNS)
        rows["engine window (Xvfb)"] = engine("window:0", SENSOR, PATTERNS, folder)
        rows["engine window, 60 Hz clock"] = engine(
            "window:0?clock=60", SENSOR, PACED_PATTERNS, folder
        )
        with virtual_board() as url:
            rows["engine virtual board (pty)"] = engine("offscreen", url, PATTERNS, folder)
        planes, quality = bitplane_rows(folder)
    added = {
        f"{kind}_{measure}": rows[f"engine {path}"][measure] - rows[f"bare loop {path}"][measure]
        for kind, path in (("offscreen", "offscreen"), ("window", "window (Xvfb)"))
        for measure in ("ms_per_frame", "cpu_ms_per_frame")
    }
    print(f"{GRID[1]}x{GRID[0]} grid, sim:// realistic noise, {PATTERNS} patterns per row\n")
    print(f"{'path':32} {'patterns/s':>11} {'ms/frame':>9} {'CPU ms/frame':>13} {'dropped':>8}")
    for name, row in rows.items():
        print(
            f"{name:32} {row['patterns_per_s']:>11.1f} {row['ms_per_frame']:>9.3f} "
            f"{row['cpu_ms_per_frame']:>13.3f} {row['dropped']:>8}"
        )
    print(
        f"\nengine adds {added['offscreen_cpu_ms_per_frame']:.3f} CPU ms/frame offscreen "
        f"({added['offscreen_ms_per_frame']:.3f} wall), {added['window_cpu_ms_per_frame']:.3f} "
        f"through the window ({added['window_ms_per_frame']:.3f} wall; target < 1 ms); "
        f"60 Hz clock: "
        f"{rows['engine window, 60 Hz clock']['patterns_per_s']:.1f} pattern pairs/s of 30"
    )
    print_bitplanes(planes, quality)
    added = {k: round(v, 3) for k, v in added.items()}
    figures = {"rows": rows, "engine_added_ms_per_frame": added, "bitplanes": planes}
    print(json.dumps({"benchmark": "scan", **figures, "ten_seconds": quality}))


if __name__ == "__main__":
    main()
