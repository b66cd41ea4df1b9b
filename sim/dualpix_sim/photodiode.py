"""A simulated photodiode behind an ADC, looking at what the projector really rendered.

Light is counted in "cell units": a pattern pixel fully lit on reflectance 1 gives 1, so with the
noise model off y₊ − y₋ = S x exactly, x being the scene's mean reflectance per pattern pixel.
Noise is drawn from a generator keyed by (seed, pattern index, half), so any pattern measured
again, in a resumed scan or another run, gets the very same value.
"""

from dataclasses import dataclass, fields
from urllib.parse import unquote

import numpy as np

from dualpix_sim.display import (
    DISPLAY_FIELDS,
    PLANE_FIELDS,
    DisplayModel,
    PlaneTiming,
    VirtualDisplay,
    dlp_planes,
    take_display,
    take_planes,
)
from dualpix_sim.scenes import fit_to_region, load_scene

HALVES = {"positive": 0, "negative": 1, "dark": 2, "flood": 3}


class SimUrlError(ValueError):
    """A ``sim://`` URL with an unknown or malformed parameter."""


@dataclass(frozen=True)
class PhotodiodeModel:
    """Gain and noise of the simulated detector chain; the defaults are noise-free."""

    gain: float = 1.0
    """output units per cell unit of light"""
    dark: float = 0.0
    """offset added to every reading, in output units"""
    ambient: float = 0.0
    """light that does not come from the projector, in cell units"""
    photons: float = 0.0
    """photoelectrons per cell unit of light in 1/60 s (one 60 Hz frame); 0: no shot noise"""
    read: float = 0.0
    """read noise, standard deviation in output units"""
    bits: int = 0
    """ADC resolution; 0 turns quantisation off"""
    full_scale: float = 0.0
    """ADC full scale in output units (saturation); 0 chooses 1.25 x the brightest reading"""

    @classmethod
    def realistic(cls) -> "PhotodiodeModel":
        """A plausible photodiode, TIA and 12-bit ADC: offset, ambient, shot and read noise."""
        return cls(dark=40.0, ambient=20.0, photons=200.0, read=1.0, bits=12)

    def reading(
        self, light, full_scale: float, rng: np.random.Generator | None, exposure: float = 1.0
    ):
        """ADC readings for ``light`` cell units from the projector: a scalar or an array
        (one value per camera pixel), noise drawn independently for each. ``exposure`` is the
        reading's share of a 1/60 s frame: the level is the light's intensity whatever it is
        (as an amplifier's output), the photons counted scale with it (a 1/1440 s bit plane
        collects 1/24 of a frame's, so more shot noise); read noise is per reading."""
        total = np.asarray(light, dtype=np.float64) + self.ambient
        photons = self.photons * exposure
        if rng is not None and photons > 0:
            total = rng.poisson(np.maximum(total, 0.0) * photons) / photons
        value = self.gain * total + self.dark
        if rng is not None and self.read > 0:
            value = value + rng.normal(0.0, self.read, size=np.shape(value))
        if full_scale > 0:
            value = np.clip(value, 0.0, full_scale)
        if self.bits > 0:
            step = full_scale / (2**self.bits)
            value = np.minimum(np.round(value / step), 2**self.bits - 1) * step
        return value

    @property
    def noisy(self) -> bool:
        return self.photons > 0 or self.read > 0

    def saturation_level(self, full_scale: float) -> float:
        """The highest reading the ADC gives (clipped light reads this); 0 without an ADC."""
        if full_scale <= 0:
            return 0.0
        return full_scale - (full_scale / 2**self.bits if self.bits > 0 else 0.0)


def noise_generator(
    model: PhotodiodeModel, seed: int, pattern_index: int, half: str, repeat: int = 0
) -> np.random.Generator | None:
    """The generator for one reading: keyed by (seed, pattern, half) so any re-measurement
    of the same frame, in a resumed scan or another run, draws the very same noise; readings
    repeated back to back (``--repeats``) add their repeat number to the key."""
    if not model.noisy:
        return None
    key = [seed, pattern_index, HALVES[half]] + ([repeat] if repeat else [])
    return np.random.default_rng(key)


class RepeatCounter:
    """Numbers back-to-back readings of the same (pattern, half): 0, 1, 2, … so repeated
    readings get fresh noise and the first one the noise of an unrepeated scan."""

    def __init__(self) -> None:
        self._last = None
        self._count = 0

    def __call__(self, pattern_index: int, half: str) -> int:
        key = (pattern_index, half)
        self._count = self._count + 1 if key == self._last else 0
        self._last = key
        return self._count


class SimPhotodiode:
    """Integrates the scene's reflectance under the projector's current frame.

    ``screen`` is anything with ``placement`` (frame_shape, region, cell, cell_means) and
    ``read_frame()`` returning the displayed frame in [0, 1]: the host's offscreen projector.
    """

    channels = 1

    def __init__(
        self,
        scene: np.ndarray,
        screen,
        model: PhotodiodeModel,
        seed: int = 0,
        display: VirtualDisplay | None = None,
        repeats: bool = False,
        sync: bool = False,
        planes: PlaneTiming | None = None,
    ):
        """``repeats``: number back-to-back readings of one frame (the scan's ``--repeats``);
        off for the virtual board, whose retries must read exactly what the first try did.
        ``sync``: a second detector on the projector's sync patch (``sync_level``).
        ``planes``: the DLP the screen's packed frames play on (:meth:`measure_planes`)."""
        self.screen = screen
        self.planes = planes
        if planes is not None and (sync or (display is not None and display.model.paced)):
            raise SimUrlError(PLANE_CONFLICT)
        self.sync_detector = sync
        self.sync_region = getattr(screen, "sync_region", None) if sync else None
        if sync and self.sync_region is None:
            raise SimUrlError(
                "sim:// sync=1 watches the projector's sync patch; give the projector one "
                "(e.g. offscreen:320x240?sync=8 with --region clear of it)"
            )
        self.sync_level: float | None = None
        """the sync detector's reading taken with the last measurement (patch light, 0..1)"""
        self.model = model
        self.seed = seed
        self.display = display or VirtualDisplay(DisplayModel(), seed)
        self._repeat = RepeatCounter() if repeats else None
        placement = screen.placement
        frame = np.zeros(placement.frame_shape)
        x, y, width, height = placement.region
        frame[y : y + height, x : x + width] = fit_to_region(scene, width, height)
        self._reflectance = frame
        self._per_cell = 1.0 / placement.cell**2
        flood_light = float(frame.sum()) * self._per_cell
        brightest = model.gain * (flood_light + model.ambient) + model.dark
        automatic = 1.25 * brightest if brightest > 0 else 1.0
        self.full_scale = model.full_scale or (automatic if model.bits else 0.0)
        self.saturation_level = model.saturation_level(self.full_scale)

    def ground_truth(self) -> dict[str, np.ndarray]:
        """What a perfect reconstruction returns: mean reflectance per pattern pixel."""
        return {"image": self.screen.placement.cell_means(self._reflectance)}

    def measure(self, pattern_index: int, half: str) -> float:
        """The reading for what the screen shows now, tagged for reproducible noise."""
        # an elementwise product and sum, not BLAS: BLAS threads contend with the GL driver's
        frame = self.screen.read_frame()
        light = float(np.multiply(frame, self._reflectance).sum()) * self._per_cell
        if self.sync_region is None:
            light = self.display.observe(*frame_clock(self.screen), light)
        else:  # both detectors see the same display: the patch is late exactly when the scene is
            x, y, width, height = self.sync_region
            patch = float(frame[y : y + height, x : x + width].mean())
            both = self.display.observe(*frame_clock(self.screen), np.array([light, patch]))
            light, self.sync_level = float(both[0]), float(both[1])
        repeat = self._repeat(pattern_index, half) if self._repeat else 0
        rng = noise_generator(self.model, self.seed, pattern_index, half, repeat)
        return float(self.model.reading(light, self.full_scale, rng))

    def measure_planes(self, tags):
        """One reading per bit plane of the packed frame shown now, triggered by each plane's
        edge: ``tags`` holds (pattern index, half) per plane in display order, None for a plane
        not read. A plane's level is what a frame of the same grid reads; its photons are the
        plane exposure's share (noise keyed by (seed, pattern, half) as frame by frame).
        Returns a function that gives the readings (a real board's come once the planes are
        over: the caller asks after showing the next frame)."""
        lights = plane_lights(self.screen, self._reflectance, len(tags)) * self._per_cell
        share = self.planes.photon_share
        out = []
        for light, tag in zip(lights, tags, strict=True):
            if tag is None:
                continue
            rng = noise_generator(self.model, self.seed, *tag)
            out.append(float(self.model.reading(float(light), self.full_scale, rng, share)))
        return lambda: out

    def describe(self) -> dict:
        return {"kind": "sim-photodiode", "full_scale": self.full_scale}

    def close(self) -> None:
        """Nothing to release; present so simulated and real sensors close alike."""


def open_sim_photodiode(query: str, screen) -> SimPhotodiode:
    """A simulated photodiode from the query of a ``sim://?scene=...&noise=...`` URL."""
    params = parse_query(query)
    scene = params.pop("scene", "camera")
    channel = params.pop("channel", None)
    sync = params.pop("sync", "0")
    if sync not in ("0", "1"):
        raise SimUrlError(f"sim:// sync={sync!r} must be 0 or 1 (a detector on the sync patch)")
    model, seed = take_model(params, "sim://", PhotodiodeModel.realistic())
    display = take_display(params, "sim://", parse_number, seed)
    planes = take_dlp(params, "sim://", screen)
    reject_unknown(params, "sim://", ("scene", "channel", "sync", *DISPLAY_FIELDS, *PLANE_FIELDS))
    scene = load_scene(scene, channel)
    return SimPhotodiode(
        scene, screen, model, seed, display, repeats=True, sync=sync == "1", planes=planes
    )


PLANE_CONFLICT = (
    "a bit-plane projector's planes are read at the DLP's trigger edges: fps, latency, jitter, "
    "settle and sync do not apply to them; leave them out (the projector's clock= paces it)"
)


def take_dlp(params: dict[str, str], where: str, screen) -> PlaneTiming | None:
    """The simulated DLP a sensor on ``screen`` watches (``exposure_us``, ``dark_us``)."""
    try:
        return take_planes(params, where, parse_number, screen)
    except ValueError as error:
        raise SimUrlError(str(error)) from None


def plane_lights(screen, weights: np.ndarray, count: int) -> np.ndarray:
    """Σ plane · weights for the first ``count`` bit planes the simulated DLP shows of the
    packed frame on ``screen``: the light each sends through ``weights`` (frame-sized)."""
    # the product and sum a grey frame of the same grid gets, element for element, so a plane
    # and a frame read the same bits (and no BLAS: its threads fight the GL driver's)
    product = np.empty(weights.shape)
    lights = []
    for plane in dlp_planes(screen.read_packed_frame(), count):
        np.multiply(plane, weights, out=product)
        lights.append(product.sum())
    return np.array(lights)


def frame_clock(screen) -> tuple[int, float]:
    """The screen's frame number and draw time, for the virtual display (0 where it has none)."""
    return getattr(screen, "frames_shown", 0), getattr(screen, "shown_at", 0.0)


def take_model(
    params: dict[str, str], where: str, realistic: PhotodiodeModel
) -> tuple[PhotodiodeModel, int]:
    """Remove ``seed``, ``noise`` and the model's fields from ``params``; build the model.

    ``noise=realistic`` starts from ``realistic`` and ``noise=off`` from the noise-free
    defaults; any field given explicitly overrides either.
    """
    seed = parse_number(params.pop("seed", "0"), "seed", int, where)
    noise = params.pop("noise", "off")
    if noise not in ("off", "realistic"):
        raise SimUrlError(f"{where} noise={noise!r} is unknown; use noise=off or noise=realistic")
    model = realistic if noise == "realistic" else PhotodiodeModel()
    overrides = {}
    for f in fields(PhotodiodeModel):
        if f.name in params:
            kind = int if f.type in (int, "int") else float
            overrides[f.name] = parse_number(params.pop(f.name), f.name, kind, where)
    return PhotodiodeModel(**{**model.__dict__, **overrides}), seed


def reject_unknown(params: dict[str, str], where: str, own: tuple[str, ...]) -> None:
    """Whatever is left in ``params`` is a typo or a parameter of something else."""
    if params:
        known = [*own, "seed", "noise", *(f.name for f in fields(PhotodiodeModel))]
        key = next(iter(params))
        raise SimUrlError(f"{where} parameter {key!r} is unknown; use {', '.join(known)}")


def parse_query(query: str) -> dict[str, str]:
    """``key=value`` pairs split on ``&``, percent-decoded (a ``+`` in a path stays a ``+``)."""
    params = {}
    for item in filter(None, query.split("&")):
        key, separator, value = item.partition("=")
        if not separator:
            raise SimUrlError(f"parameter {unquote(key)!r} has no value; write key=value")
        params[unquote(key)] = unquote(value)
    return params


def parse_number(text: str, name: str, kind: type, where: str):
    """A finite non-negative number from a URL parameter, or a SimUrlError naming it."""
    try:
        value = kind(text)
    except ValueError:
        raise SimUrlError(f"{where} {name}={text!r} is not a number") from None
    if not np.isfinite(value) or value < 0:
        raise SimUrlError(f"{where} {name}={text!r} must be a finite number >= 0")
    return value
