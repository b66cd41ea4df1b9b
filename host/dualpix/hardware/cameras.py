"""Cameras chosen by URL: the simulator, a folder of images taken by any tool, or OpenCV.

A camera returns one image per displayed frame, tagged with the pattern index and half.
Summing its pixels makes it a single-pixel sensor (:class:`IntegratedCamera`), as the paper
does when it integrates the camera into one detector.
"""

import math
import re
from pathlib import Path
from urllib.parse import parse_qsl, unquote, urlsplit

import numpy as np

from dualpix.errors import DualpixError
from dualpix.hardware.hdr import HdrCamera, parse_exposures
from dualpix.hardware.interfaces import Camera, ground_truth_of, reads_planes
from dualpix.io.images import load_image

FOLDER_SUFFIXES = (".npy", ".tif", ".tiff", ".png")
LOG2_EXPOSURE_BACKENDS = ("DSHOW", "MSMF")
"""OpenCV backends whose CAP_PROP_EXPOSURE is log2 of seconds"""
EXPOSURE_TOLERANCE = 0.25
"""how far a read-back exposure may be from the one asked for (drivers round to their steps;
the merge uses what was read back)"""


def open_camera(url: str, screen) -> Camera:
    """``camera://sim?...``, ``camera://folder/PATH`` or ``camera://opencv/INDEX_OR_FILE``.

    PATH and FILE are relative to the working directory; an absolute one starts with a second
    slash: ``camera://folder//data/run1``.
    """
    parts = urlsplit(url)
    options = parse_qsl(parts.query, keep_blank_values=True)
    exposures = [value for key, value in options if key == "exposures"]
    if exposures:
        rest = "&".join(
            item for item in parts.query.split("&") if not item.startswith("exposures=")
        )
        camera = open_camera(parts._replace(query=rest).geturl(), screen)
        return HdrCamera(camera, parse_exposures(exposures[-1]))
    if parts.scheme != "camera":
        raise DualpixError(
            f"camera URL {url!r} must start with camera:// "
            "(camera://sim?scene=card, camera://folder/PATH or camera://opencv/0)"
        )
    if parts.netloc == "sim" and parts.path:
        raise DualpixError(
            f"camera URL {url!r}: put simulator settings after '?', e.g. camera://sim?scene=card"
        )
    if parts.netloc == "folder" and parts.query:
        raise DualpixError(f"camera URL {url!r}: a folder camera takes no '?' options")
    if parts.netloc == "sim":
        from dualpix_sim.camera import open_sim_camera
        from dualpix_sim.photodiode import SimUrlError

        try:
            return open_sim_camera(parts.query, screen)
        except SimUrlError as error:
            raise DualpixError(str(error)) from None
    # what follows "camera://folder/" is the path as written: relative, or absolute with a
    # second slash (camera://folder//data/run1), as in sqlite:/// URLs
    target = unquote(parts.path[1:])
    if parts.netloc == "folder":
        return FolderCamera(Path(target))
    if parts.netloc == "opencv":
        return OpenCVCamera(target, dict(parse_qsl(parts.query)))
    raise DualpixError(
        f"camera URL {url!r}: unknown camera {parts.netloc!r}; use sim, folder or opencv"
    )


class FolderCamera:
    """Images captured by another tool while it projected dualpix's patterns.

    Names: ``dark.EXT``, ``flood.EXT``, and ``positive-NNNNNN.EXT`` / ``negative-NNNNNN.EXT``
    with the pattern index in six digits (validation patterns continue the numbering after
    the scan's), EXT one of .npy, .tif, .tiff, .png. Bracketed takes (``exposures=``) add the
    multiplier: ``positive-000012-x4.png``.
    """

    saturation_level = 1.0
    """the top code of 8- and 16-bit images as read; float images are taken on that scale"""

    def __init__(self, folder: Path):
        if not folder.is_dir():
            raise DualpixError(f"camera folder {folder}: no such directory")
        self.folder = folder
        self.exposure: float | None = None

    def set_exposure(self, multiplier: float) -> float:
        """Read the takes at ``multiplier`` from now on (``STEM-xMULTIPLIER.EXT``)."""
        self.exposure = multiplier
        return multiplier

    def measure(self, pattern_index: int, half: str) -> np.ndarray:
        stem = half if half in ("dark", "flood") else f"{half}-{pattern_index:06d}"
        if self.exposure is not None:
            stem += f"-x{self.exposure:g}"
        for suffix in FOLDER_SUFFIXES:
            path = self.folder / f"{stem}{suffix}"
            if path.is_file():
                return load_image(path)
        raise DualpixError(
            f"camera folder {self.folder}: no image {stem}.* (one of "
            f"{', '.join(FOLDER_SUFFIXES)}); capture it or scan fewer patterns"
        )

    def describe(self) -> dict:
        return {"kind": "folder", "folder": str(self.folder)}

    def close(self) -> None:
        """Nothing is held open between images."""


class OpenCVCamera:
    """A camera (or a video file) through OpenCV's VideoCapture.

    ``exposure`` is set where the driver allows it and the outcome recorded; ``flush`` frames
    are discarded before each image so the one kept was exposed after the frame was shown.
    Bracketing sets multiples of that exposure (or of the driver's own) and reads each back.
    """

    READ_ATTEMPTS = 3
    saturation_level = 1.0
    """the top code (255 or 65535) as read"""

    def __init__(self, source: str, options: dict[str, str]):
        try:
            import cv2
        except ImportError:
            raise DualpixError(
                "camera://opencv needs OpenCV; install it with pip install 'dualpix[camera]'"
            ) from None
        self._cv2 = cv2
        unknown = set(options) - {"exposure", "flush"}
        if unknown:
            raise DualpixError(
                f"camera://opencv option {sorted(unknown)[0]!r} is unknown; use exposure, flush"
            )
        target = int(source) if re.fullmatch(r"\d+", source or "") else source
        if target == "":
            raise DualpixError("camera://opencv needs a device index or a file, e.g. opencv/0")
        self._capture = cv2.VideoCapture(target)
        if not self._capture.isOpened():
            raise DualpixError(f"camera://opencv/{source}: cannot open it; check the index/path")
        self.flush = _option_int(options, "flush", 0)
        self.exposure_applied = None
        if "exposure" in options:
            value = _option_float(options, "exposure")
            self.exposure_applied = bool(self._capture.set(cv2.CAP_PROP_EXPOSURE, value))
        self.source = source
        self.backend = self._capture.getBackendName()
        self._base_exposure = self._capture.get(cv2.CAP_PROP_EXPOSURE)
        """what bracketing multiplies: the exposure set above, else the driver's at opening"""

    def set_exposure(self, multiplier: float) -> float:
        """Expose ``multiplier`` times the base exposure and read it back; returns the
        multiplier the driver reports. CAP_PROP_EXPOSURE is log2 seconds on DirectShow and
        Media Foundation, linear (V4L2: 100 µs units) elsewhere."""
        cv2, base, name = self._cv2, self._base_exposure, f"camera://opencv/{self.source}"
        logarithmic = self.backend in LOG2_EXPOSURE_BACKENDS
        if self.exposure_applied is not False and not logarithmic and base <= 0:
            raise DualpixError(
                f"{name}: {self.backend} reports no exposure ({base:g}) to bracket around; give "
                "exposure=VALUE in the driver's units (a video file cannot be bracketed)"
            )
        value = base + math.log2(multiplier) if logarithmic else base * multiplier
        if self.exposure_applied is False or not self._capture.set(cv2.CAP_PROP_EXPOSURE, value):
            raise DualpixError(
                f"{name}: {self.backend} does not set the exposure (CAP_PROP_EXPOSURE); drop "
                "exposures=, or bracket into a camera://folder of takes named …-xMULTIPLIER"
            )
        reported = self._capture.get(cv2.CAP_PROP_EXPOSURE)
        actual = 2.0 ** (reported - base) if logarithmic else reported / base
        if not abs(actual / multiplier - 1.0) <= EXPOSURE_TOLERANCE:
            raise DualpixError(
                f"{name}: exposure {value:g} was asked for, {self.backend} reports {reported:g}; "
                "turn the camera's auto exposure off, or choose exposures= it can take"
            )
        return actual

    def measure(self, pattern_index: int, half: str) -> np.ndarray:
        for _ in range(self.flush):
            self._capture.grab()
        for _ in range(self.READ_ATTEMPTS):
            ok, frame = self._capture.read()
            if ok and frame is not None:
                return _grey(frame, self._cv2)
        raise DualpixError(
            f"camera://opencv/{self.source}: no image for pattern {pattern_index} ({half}) "
            f"after {self.READ_ATTEMPTS} attempts; check the camera, then resume the scan"
        )

    def describe(self) -> dict:
        return {"kind": "opencv", "source": self.source, "exposure_set": str(self.exposure_applied)}

    def close(self) -> None:
        self._capture.release()


def _grey(frame: np.ndarray, cv2) -> np.ndarray:
    if frame.ndim == 3:
        frame = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
    scale = 65535.0 if frame.dtype == np.uint16 else 255.0
    return frame.astype(np.float32) / scale


def _option_int(options: dict[str, str], name: str, default: int) -> int:
    text = options.get(name, str(default))
    if not re.fullmatch(r"\d+", text):
        raise DualpixError(f"camera://opencv {name}={text!r} must be a whole number")
    return int(text)


def _option_float(options: dict[str, str], name: str) -> float:
    try:
        return float(options[name])
    except ValueError:
        raise DualpixError(f"camera://opencv {name}={options[name]!r} is not a number") from None


class IntegratedCamera:
    """A camera as one detector: the sum of its pixels (and channels) per frame."""

    channels = 1

    def __init__(self, camera: Camera):
        self.camera = camera

    def measure(self, pattern_index: int, half: str) -> float:
        return float(np.sum(self.camera.measure(pattern_index, half), dtype=np.float64))

    def __getattr__(self, name: str):
        """``measure_planes`` where the camera reads bit planes (a simulated one), summed like
        ``measure``; otherwise the attribute is missing, as on the camera."""
        if name != "measure_planes" or not reads_planes(self.camera):
            raise AttributeError(name)
        camera = self.camera

        def measure_planes(tags):
            images = camera.measure_planes(tags)

            def readings():
                got = images()
                return None if got is None else [float(np.sum(i, dtype=np.float64)) for i in got]

            return readings

        return measure_planes

    def ground_truth(self) -> dict[str, np.ndarray]:
        """A simulated camera's dual photograph Tᵀ1 is exactly this detector's image."""
        truth = ground_truth_of(self.camera)
        if not truth:
            return {}
        dual = truth["dual"]
        return {"image": dual.sum(axis=-1) if dual.ndim == 3 else dual}

    def describe(self) -> dict:
        return {"integrated": "1", **self.camera.describe()}

    def close(self) -> None:
        self.camera.close()
