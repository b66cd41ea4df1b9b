"""Checking a light transport against photographs it never saw (the paper's Fig. 5).

For each held-out random pattern the relit image T l is compared with what the camera really
took under that pattern: the positive half less the dark frame (what a photograph shows), and
the differential y₊ − y₋ (which cancels dark level and ambient light exactly). Random halves
all light about half the cells, so they hide errors in the mean and the low frequencies: the
structured patterns a scan holds (any images shown as grey levels) and the flood frame (T 1
against flood less dark) are compared too, one relative error each.
"""

from dataclasses import dataclass

import numpy as np

from dualpix.errors import DualpixError
from dualpix.patterns import halves
from dualpix.reconstruction.metrics import psnr_from_mse
from dualpix.reconstruction.transport.light_transport import LightTransport


@dataclass(frozen=True)
class PatternError:
    """How far one relit image is from its photograph (less the dark frame)."""

    name: str
    relative_error: float | None
    """||T l − (image − dark)|| / ||image − dark||; None where the photograph is black"""
    psnr_db: float | None
    """peak = the photograph's brightest value; None where it is black"""


@dataclass(frozen=True)
class ValidationReport:
    patterns: int
    """held-out random patterns compared (0: the scan has none)"""
    relative_error: float | None
    """||T l₊ − (y₊ − dark)|| / ||y₊ − dark|| over all held-out patterns and pixels"""
    psnr_db: float | None
    """of the relit positive halves, peak = the brightest measured value"""
    differential_error: float | None
    """||T s − (y₊ − y₋)|| / ||y₊ − y₋||"""
    structured: tuple[PatternError, ...] = ()
    """each structured validation pattern (``scan transport --validation-patterns``)"""
    flood: PatternError | None = None
    """T 1 against the ``flood`` frame less ``dark``; None: the scan has no flood frame"""


def validate(transports: list[LightTransport], acquisition) -> ValidationReport:
    """Relight every held-out pattern, each structured one and the flood frame, and compare
    them with the measured images."""
    held_out, structured = acquisition.validation, acquisition.structured
    if held_out is None and structured is None:
        raise DualpixError(
            f"{acquisition.path}: no validation patterns; scan with --validation V (random) or "
            "--validation-patterns DIR (structured) to hold some out"
        )
    camera = tuple(acquisition.positive.shape[1:])
    _check_transports(transports, acquisition.pattern_shape, camera)
    dark = acquisition.dark if acquisition.dark is not None else 0.0
    count, relative, psnr_db, differential = 0, None, None, None
    if held_out is not None:
        count, (relative, psnr_db, differential) = _random(transports, acquisition, dark)
    frames = []
    series = (structured.names, structured.patterns, structured.images) if structured else ()
    for name, levels, image in zip(*series, strict=True):
        relit = _relit(transports, levels, camera)
        frames.append(_compare(acquisition.path, name, relit, image.astype(np.float64) - dark))
    flood = None
    if acquisition.flood is not None:
        relit = _relit(transports, np.ones(acquisition.pattern_shape), camera)
        measured = acquisition.flood.astype(np.float64) - dark
        flood = _compare(acquisition.path, "flood", relit, measured)
    return ValidationReport(count, relative, psnr_db, differential, tuple(frames), flood)


def _check_transports(transports, shape: tuple[int, int], camera: tuple) -> None:
    channels = camera[2] if len(camera) == 3 else 1
    if len(transports) != channels:
        raise DualpixError(
            f"{len(transports)} transport channel(s) for a scan with {channels} channel(s)"
        )
    if transports[0].projector_shape != shape or transports[0].camera_shape != camera[:2]:
        raise DualpixError(
            "the transport's camera or projector size does not match this scan; "
            "validate it against the scan it was reconstructed from"
        )


def _relit(transports, pattern: np.ndarray, camera: tuple) -> np.ndarray:
    """T l for every channel, in the camera's shape."""
    return np.stack([t.relight(pattern) for t in transports], axis=-1).reshape(camera)


def _random(transports, acquisition, dark):
    """The held-out random patterns: their count and (relative error, PSNR, differential)."""
    held_out = acquisition.validation
    shape = acquisition.pattern_shape
    camera = held_out.positive.shape[1:]
    signs = held_out.signs(shape[0] * shape[1], np.int8)
    sums = np.zeros(4)
    peak = 0.0
    for index, row in enumerate(signs):
        lit, _ = halves(row, shape)
        relit = _relit(transports, lit, camera)
        difference = _relit(transports, row, camera)
        positive = held_out.positive[index].astype(np.float64)
        photo = positive - dark
        measured = positive - held_out.negative[index]
        if not (np.all(np.isfinite(photo)) and np.all(np.isfinite(measured))):
            raise DualpixError(
                f"{acquisition.path}: held-out pattern {index} or the dark frame holds NaN or "
                "infinite values; the scan file is damaged, measure its validation patterns again"
            )
        with np.errstate(over="ignore", invalid="ignore"):  # overflow is refused below
            sums += [
                np.sum((relit - photo) ** 2),
                np.sum(photo**2),
                np.sum((difference - measured) ** 2),
                np.sum(measured**2),
            ]
        peak = max(peak, float(np.max(photo)))
    values = len(signs) * int(np.prod(camera))
    return len(signs), _report(acquisition.path, sums, peak, values)


def _overflow(path) -> DualpixError:
    return DualpixError(
        f"{path}: comparing the relit images with the held-out photographs overflowed "
        "(values beyond float64's range); check the transport and the scan"
    )


def _report(path, sums: np.ndarray, peak: float, values: int) -> tuple[float, float, float]:
    """The random patterns' figures from the sums of squares, refused as one line where they
    would print inf or NaN: an overflow, or photographs with no light to compare with."""
    if not np.all(np.isfinite(sums)):
        raise _overflow(path)
    if sums[1] == 0 or sums[3] == 0 or peak <= 0:
        raise DualpixError(
            f"{path}: the held-out photographs are black (no light above the dark frame), so "
            "there is nothing to compare the relit images with; check the scan"
        )
    with np.errstate(over="ignore", divide="ignore"):
        relative = float(np.sqrt(sums[0] / sums[1]))
        differential = float(np.sqrt(sums[2] / sums[3]))
        psnr_db = psnr_from_mse(sums[0] / values, peak)
    if not (np.isfinite(relative) and np.isfinite(differential)):
        raise _overflow(path)
    return relative, psnr_db, differential


def _compare(path, name: str, relit: np.ndarray, photo: np.ndarray) -> PatternError:
    """One relit image against its photograph; no figures (None) for a black photograph,
    which has nothing to compare with."""
    if not np.all(np.isfinite(photo)):
        raise DualpixError(
            f"{path}: the {name} image or the dark frame holds NaN or infinite values; the scan "
            "file is damaged"
        )
    with np.errstate(over="ignore", invalid="ignore"):  # overflow is refused below
        error, reference = np.sum((relit - photo) ** 2), np.sum(photo**2)
    peak = float(np.max(photo))
    if not (np.isfinite(error) and np.isfinite(reference)):
        raise _overflow(path)
    if reference == 0 or peak <= 0:
        return PatternError(name, None, None)
    with np.errstate(over="ignore", divide="ignore"):
        relative = float(np.sqrt(error / reference))
    if not np.isfinite(relative):
        raise _overflow(path)
    return PatternError(name, relative, psnr_from_mse(error / photo.size, peak))
