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

    python benchmarks/emulated_pico.py [--runs 20]
"""

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

from dualpix.acquisition.scan import ScanPlan, scan_single_pixel
from dualpix.errors import DualpixError
from dualpix.hardware.pico_image import firmware_files, firmware_uf2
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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=20, help="boots of each kind")
    args = parser.parse_args()
    reason = missing_reason()
    if reason is not None:
        sys.exit(f"emulated Pico: {reason}")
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
