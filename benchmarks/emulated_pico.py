"""Emulated Pico benchmark: boot to the firmware answering, and scans opened at enumeration.

Each run boots a fresh emulated RP2040 (rp2040js under Node) from the UF2 that ``dualpix
firmware uf2`` writes (firmware precompiled to .mpy), opens its pty the moment USB enumerates
and scans at once (HELLO until the firmware answers, then a small scan of the virtual screen).
The baseline, in the same run and alternating with it, is the same firmware as source files
(what ``mpremote cp`` puts on a board), which MicroPython compiles at every boot.

Targets: the UF2 boots to the firmware's first frame (its boot INFO) in under 5 s from launch;
every scan opened at enumeration completes (20 of 20). Times are wall-clock seconds on this
machine: the emulator runs at a fraction of real time, so a real Pico boots several times
faster. Prints a table, then one JSON line with every figure.

``--planes`` instead scans 24 bit planes per 60 Hz frame (694 us planes, in the chip's own
time) through the plane stream: 192 patterns of 16x16 (17 packed frames), at the hardware
checklist's window beside a longer one, and counts the frames measured again and the batches
that said edges were missed (target: none at the checklist's window).

    python benchmarks/emulated_pico.py [--runs 20] [--planes]
"""

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import h5py
import numpy as np

from dualpix.acquisition import scan as scan_module
from dualpix.acquisition.scan import ScanPlan, scan_single_pixel
from dualpix.errors import DualpixError
from dualpix.hardware.pico_image import firmware_files, firmware_uf2
from dualpix_sim.board import VirtualBoard, make_model
from dualpix_sim.emulated_pico import EmulatedPico, board_label, missing_reason
from dualpix_sim.screen import new_screen_name

TARGET_BOOT_S = 5.0
PLAN = ScanPlan((4, 4), 4, seed=1)
URL = "integration_us=1000&samples=4&timeout_ms=200&retries=100"
"""HELLO every 0.2 s from enumeration on, so the time to the answer is known to 0.2 s."""


def one_run(compiled: bool, folder: Path) -> dict:
    screen = new_screen_name()
    uf2 = firmware_uf2(firmware_files(compiled=compiled), board_label(screen))
    pico = EmulatedPico(uf2, "camera", screen=screen)
    started = time.monotonic()
    try:
        path = pico.start()
        enumerated = time.monotonic() - started
        try:
            summary = scan_single_pixel(
                PLAN,
                f"serial://{path}?{URL}",
                "offscreen",
                folder / "scan.h5",
                overwrite=True,
                progress=False,
            )
            ok = summary.measured == PLAN.count
        except DualpixError as error:
            print(f"  failed: {error}", file=sys.stderr)
            ok = False
        first_frame = pico.first_output_s
        return {
            "enumerated_s": enumerated,
            "first_frame_s": first_frame,
            "scan_s": time.monotonic() - started,
            "ok": ok,
            "resets": pico.resets,
        }
    finally:
        pico.stop()


PLANE_PLAN = ScanPlan((16, 16), 192, seed=4)
PLANE_PROJECTOR = "offscreen?bitplanes=24&clock=60"
PLANE_WINDOWS = {
    "checklist": "settle_us=100&integration_us=300&samples=8",
    "longer": "settle_us=50&integration_us=400&samples=4",
}


PICO_CODES = 4096


def plane_reference(folder: Path) -> tuple[dict, float]:
    """The same bit-plane scan through the virtual board (noise off): its datasets and its
    ADC step, to tell every emulated run's readings right or shifted."""
    model, seed = make_model("off", 0)
    with VirtualBoard("ascent", model, seed) as board:
        url = f"serial://{board.path}?{PLANE_WINDOWS['checklist']}&trigger=rising"
        scan_single_pixel(PLANE_PLAN, url, PLANE_PROJECTOR, folder / "ref.h5", progress=False)
    with h5py.File(folder / "ref.h5", "r") as handle:
        step = float(handle.attrs["sensor_scale"])  # the virtual board's units per code
    return _datasets(folder / "ref.h5"), step


def _datasets(path: Path) -> dict:
    with h5py.File(path, "r") as handle:
        return {name: handle[name][()] for name in ("dark", "flood", "positive", "negative")}


def _same_within_steps(path: Path, reference: tuple[dict, float]) -> bool:
    """Every reading the virtual board's within half a 12-bit plus half a 16-bit step."""
    want, step = reference
    got = _datasets(path)
    scale = step * 2**16 / PICO_CODES
    return all(
        np.allclose(got[name] * scale, want[name], rtol=0, atol=(step * 16 + step) / 2)
        for name in want
    )


def plane_run(window: str, folder: Path, reference) -> dict:
    """One bit-plane scan through a freshly booted emulated Pico; what its sensor counted and
    whether every reading is the virtual board's (none shifted)."""
    screen = new_screen_name()
    uf2 = firmware_uf2(firmware_files(), board_label(screen))
    pico = EmulatedPico(uf2, "ascent", screen=screen)
    sensors = []
    real = scan_module.open_sensor

    def capture(url, projector):
        sensors.append(real(url, projector))
        return sensors[-1]

    url = f"serial://{pico.start()}?{window}&trigger=rising&timeout_ms=2000&retries=30"
    scan_module.open_sensor = capture
    try:
        summary = scan_single_pixel(
            PLANE_PLAN, url, PLANE_PROJECTOR, folder / "planes.h5", overwrite=True, progress=False
        )
        result = {
            "completed": True,
            "remeasured": summary.loop.remeasured,
            "dropped_refreshes": summary.frames.dropped,
            "right": _same_within_steps(folder / "planes.h5", reference),
        }
    except DualpixError as error:
        result = {"completed": False, "remeasured": None, "dropped_refreshes": None, "right": None}
        result["error"] = str(error)
    finally:
        scan_module.open_sensor = real
        pico.stop()
    result["missed_edge_batches"] = sensors[0].board.stats.missed_edges if sensors else None
    result["frames_unseen"] = pico.frames_unseen
    return result


def planes_main(runs: int) -> None:
    start_load = os.getloadavg()
    results = {name: [] for name in PLANE_WINDOWS}
    with tempfile.TemporaryDirectory() as scratch:
        reference = plane_reference(Path(scratch))
        for run in range(runs):
            for name, window in PLANE_WINDOWS.items():
                results[name].append(plane_run(window, Path(scratch), reference))
                print(f"run {run + 1} {name}: {results[name][-1]}", file=sys.stderr)
    load = os.getloadavg()
    print(f"load average {start_load[0]:.2f} at the start, {load[0]:.2f} at the end")
    print(f"24 planes @ 60 Hz, {PLANE_PLAN.count} patterns of 16x16 per run, chip time")
    print(
        f"{'window':44} {'runs':>5} {'completed':>10} {'again':>6} {'missed':>7} "
        f"{'dropped':>8} {'unseen':>7} {'right':>6}"
    )
    figures = {}
    for name, rows in results.items():
        done = [r for r in rows if r["completed"]]
        row = {
            "window": PLANE_WINDOWS[name],
            "runs": len(rows),
            "completed": len(done),
            "remeasured": sum(r["remeasured"] for r in done),
            "missed_edge_batches": sum(r["missed_edge_batches"] or 0 for r in rows),
            "dropped_refreshes": sum(r["dropped_refreshes"] for r in done),
            "frames_unseen": sum(r["frames_unseen"] for r in rows),
            "right": sum(bool(r["right"]) for r in rows),
        }
        figures[name] = row
        print(
            f"{row['window']:44} {row['runs']:>5} {row['completed']:>10} "
            f"{row['remeasured']:>6} {row['missed_edge_batches']:>7} "
            f"{row['dropped_refreshes']:>8} {row['frames_unseen']:>7} {row['right']:>6}"
        )
    print("again: frames measured again; missed: batches that said the firmware missed edges;")
    print("dropped: the host's 60 Hz refreshes it was late for (each starts the stream again);")
    print("unseen: frames the emulator's side polled too late to play in order (their edges")
    print("reach the chip at once, so the firmware rightly reports them missed); right: runs")
    print("whose every reading is the virtual board's within the ADCs' half steps")
    print(json.dumps({"load_start": start_load, "load_end": load, "planes": figures}))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=20, help="boots of each kind")
    parser.add_argument("--planes", action="store_true", help="24 planes @ 60 Hz rows instead")
    args = parser.parse_args()
    reason = missing_reason()
    if reason is not None:
        sys.exit(f"emulated Pico: {reason}")
    if args.planes:
        planes_main(args.runs)
        return
    kinds = {"uf2 (.mpy)": True, "source (.py)": False}
    results = {name: [] for name in kinds}
    start_load = os.getloadavg()
    with tempfile.TemporaryDirectory() as scratch:
        for run in range(args.runs):
            for name, compiled in kinds.items():
                result = one_run(compiled, Path(scratch))
                results[name].append(result)
                print(f"run {run + 1} {name}: {result}", file=sys.stderr)
    load = os.getloadavg()
    print(
        f"load average {start_load[0]:.2f} at the start, {load[0]:.2f} {load[1]:.2f} "
        f"{load[2]:.2f} at the end; {os.cpu_count()} CPUs"
    )
    print(
        f"{'firmware as':<14} {'runs':>5} {'ok':>4} {'enumerated s':>13} {'first frame s':>14} "
        f"{'max first frame':>16}"
    )
    figures = {}
    for name, runs in results.items():
        first = [r["first_frame_s"] for r in runs if r["first_frame_s"] is not None]
        row = {
            "runs": len(runs),
            "completed": sum(r["ok"] for r in runs),
            "enumerated_median_s": statistics.median(r["enumerated_s"] for r in runs),
            "first_frame_median_s": statistics.median(first) if first else None,
            "first_frame_max_s": max(first) if first else None,
        }
        figures[name] = row
        print(
            f"{name:<14} {row['runs']:>5} {row['completed']:>4} "
            f"{row['enumerated_median_s']:>13.2f} {row['first_frame_median_s'] or 0:>14.2f} "
            f"{row['first_frame_max_s'] or 0:>16.2f}"
        )
    uf2 = figures["uf2 (.mpy)"]
    verdict = uf2["first_frame_max_s"] is not None and uf2["first_frame_max_s"] < TARGET_BOOT_S
    print(
        f"target: launch to the firmware's first frame (boot INFO) under {TARGET_BOOT_S} s: "
        f"{'met' if verdict else 'not met'}; scans completed {uf2['completed']}/{uf2['runs']}"
    )
    print(json.dumps({"load_start": start_load, "load_end": load, "figures": figures}))


if __name__ == "__main__":
    main()
