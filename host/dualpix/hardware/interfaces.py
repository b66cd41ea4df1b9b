"""What the scan engine asks of a sensor, a camera and the screen a simulated one watches.

The simulator meets these by shape (it never imports dualpix). Every member the host uses is
declared here: the ones every device has in ``PhotodiodeSensor`` and ``Camera``, and each
optional capability as a small runtime-checkable protocol, read through the helpers below so
that no caller guesses at attribute names.
"""

from collections.abc import Callable
from typing import Protocol, runtime_checkable

import numpy as np

from dualpix.patterns import Placement


class Screen(Protocol):
    """What a simulated sensor looks at: the projector's region and its displayed frame."""

    placement: Placement

    def read_frame(self) -> np.ndarray: ...


class PhotodiodeSensor(Protocol):
    """One value per displayed frame (per channel: ``channels`` values for a board with
    several inputs)."""

    channels: int

    def measure(self, pattern_index: int, half: str) -> float: ...

    def describe(self) -> dict: ...

    def close(self) -> None: ...


class Camera(Protocol):
    """One image per displayed frame: (H, W) or (H, W, channels), float32."""

    def measure(self, pattern_index: int, half: str) -> np.ndarray: ...

    def describe(self) -> dict: ...

    def close(self) -> None: ...


@runtime_checkable
class HasGroundTruth(Protocol):
    """A simulated device: the images the scan should reconstruct, stored in the file."""

    def ground_truth(self) -> dict[str, np.ndarray]: ...


@runtime_checkable
class ReportsSaturation(Protocol):
    """A device whose readings clip: the value a clipped reading has (0 or None: unknown)."""

    saturation_level: float | None


@runtime_checkable
class SetsExposure(Protocol):
    """A camera whose exposure can be set, as a multiple of its own; returns the multiple it
    really took (drivers round to their steps)."""

    def set_exposure(self, multiplier: float) -> float: ...


@runtime_checkable
class WatchesSyncPatch(Protocol):
    """A sensor with a second detector on the projector's sync patch: ``sync_detector`` says
    whether it is fitted, ``sync_level`` is its reading with the last measurement."""

    sync_detector: bool
    sync_level: float | None


@runtime_checkable
class ReadsPlanes(Protocol):
    """A sensor triggered by a DLP's planes: ``measure_planes(tags)``, called right after a
    packed frame is shown, reads each of its bit planes at its trigger edge, ``tags`` holding
    (pattern index, half) per plane in display order (None: a plane not read). It returns a
    function, called once the planes are over (after the next frame is shown: a frame's last
    plane ends when the next frame begins), that gives the readings of the tagged planes in
    order, or None when it cannot prove which plane each reading belongs to (a missed or extra
    trigger edge): the frame must be shown and measured again."""

    def measure_planes(self, tags: list) -> Callable[[], list | None]: ...


def reads_planes(device: object) -> bool:
    """Whether the device reads bit planes at their trigger edges."""
    return isinstance(device, ReadsPlanes)


def ground_truth_of(device: object) -> dict[str, np.ndarray]:
    """A simulated device's ground truth; {} for a real one."""
    return device.ground_truth() if isinstance(device, HasGroundTruth) else {}


def saturation_level_of(device: object) -> float:
    """The level at which the device's readings clip; 0.0 where it is not known."""
    return float(device.saturation_level or 0.0) if isinstance(device, ReportsSaturation) else 0.0


def watches_sync_patch(device: object) -> bool:
    """Whether the device has a detector on the projector's sync patch."""
    return isinstance(device, WatchesSyncPatch) and bool(device.sync_detector)
