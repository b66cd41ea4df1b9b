"""Bit-plane scans' part of the scan engine: what a bit-plane scan may be started with, and its
dark and flood readings, taken as planes like every other reading (the loop's ``_planes`` runs
the rest)."""

import time

import numpy as np

from dualpix.acquisition.loop import FRAME_ATTEMPTS, LOST_PLANES
from dualpix.errors import DualpixError
from dualpix.hardware.interfaces import reads_planes


def reference_reading(projector, sensor, grid: np.ndarray, half: str, options):
    """The dark or flood reading and how many times its frame was shown again: a blank or lit
    frame, or the first plane of a packed frame (so it has the exposure, and the photons, of
    every other plane)."""
    if projector.bitplanes:
        for again in range(FRAME_ATTEMPTS):
            projector.show_planes([grid])
            values = sensor.measure_planes([(0, half)])()
            if values is not None:
                return np.asarray(values[0], dtype=np.float32), again
        raise DualpixError(LOST_PLANES)
    if half == "dark":
        projector.blank()
    else:
        projector.show(grid)
    time.sleep(options.wait)
    return np.asarray(sensor.measure(0, half), dtype=np.float32), 0


def projector_mode(projector) -> str:
    """How halves reach the display, as the file records it (docs/formats.md)."""
    return "bitplanes" if projector.bitplanes else "frames"


def check_plane_mode(mode: str, projector, sensor, setup, options) -> None:
    """A bit-plane scan needs a sensor triggered by the planes, one reading per plane and no
    software wait; a resumed scan keeps the projector mode it was started in (the photons per
    reading differ between the modes)."""
    if setup.stored_mode not in (None, projector_mode(projector)):
        raise DualpixError(
            f"--resume: the file was scanned with {setup.stored_mode} ("
            f"{setup.projector_spec!r} gives {projector_mode(projector)}); resume with a "
            "projector of the same mode and bitplanes="
        )
    if not projector.bitplanes:
        return
    n = projector.bitplanes
    if setup.stored_mode is not None and setup.stored_planes not in (None, n):
        raise DualpixError(
            f"--resume: the file was scanned with bitplanes={setup.stored_planes}, not {n}; "
            "resume with the same bitplanes="
        )
    if mode != "single-pixel":
        raise DualpixError(
            f"bitplanes={n} is for single-pixel scans (a camera does not take 1,440 frames a "
            "second); scan transport with a projector without bitplanes"
        )
    if not reads_planes(sensor):
        raise DualpixError(
            f"{setup.url} cannot read bit planes (no reading per DLP trigger edge); use a board "
            "with trigger=rising or falling, sim:// or camera://sim, or leave bitplanes out"
        )
    if options.repeats != 1 or options.wait:
        raise DualpixError(
            f"bitplanes={n} reads each plane once at its trigger edge: --repeats and --wait do "
            "not apply; leave them out (a board's samples= and settle_us= set the reading)"
        )
