"""A simulated camera watching a projector-camera scene with a known light transport T.

It reads back the frame the projector really rendered, averages it over each pattern pixel
(the light each projector cell sends) and renders the camera image T l through the same
detector model as the photodiode, per pixel, with noise keyed by (seed, pattern, half).
"""

import re

import numpy as np

from dualpix_sim.display import (
    DISPLAY_FIELDS,
    PLANE_FIELDS,
    DisplayModel,
    PlaneTiming,
    VirtualDisplay,
    dlp_planes,
    take_display,
)
from dualpix_sim.photodiode import (
    PLANE_CONFLICT,
    PhotodiodeModel,
    RepeatCounter,
    SimUrlError,
    frame_clock,
    noise_generator,
    parse_number,
    parse_query,
    reject_unknown,
    take_dlp,
    take_model,
)
from dualpix_sim.transport_scene import SCENES, make_scene

REALISTIC_CAMERA = PhotodiodeModel(dark=0.02, ambient=0.005, photons=4000.0, read=0.002, bits=12)
"""a 12-bit machine-vision camera: ~4000 e- at a white pixel under full light, low read noise"""


class SimCamera:
    """Camera images of a simulated scene under whatever the screen displays."""

    def __init__(
        self,
        scene,
        screen,
        model: PhotodiodeModel,
        seed: int = 0,
        display: VirtualDisplay | None = None,
        planes: PlaneTiming | None = None,
    ):
        self.scene = scene
        self.screen = screen
        self.planes = planes
        """the DLP the screen's packed frames play on (:meth:`measure_planes`), or None"""
        if planes is not None and display is not None and display.model.paced:
            raise SimUrlError(PLANE_CONFLICT)
        self.model = model
        self.seed = seed
        self.display = display or VirtualDisplay(DisplayModel(), seed)
        self._repeat = RepeatCounter()
        self.exposure = 1.0
        self.shape = tuple(scene.camera_shape) + ((scene.channels,) if scene.channels > 1 else ())
        flood = np.ones(scene.projector_shape[0] * scene.projector_shape[1])
        brightest = max(float(scene.render(flood, channel=c).max()) for c in range(scene.channels))
        peak = model.gain * (brightest + model.ambient) + model.dark
        self.full_scale = model.full_scale or (1.25 * peak if model.bits and peak > 0 else 0.0)
        if model.bits and self.full_scale == 0:
            self.full_scale = 1.0
        self.saturation_level = model.saturation_level(self.full_scale)

    def measure(self, pattern_index: int, half: str) -> np.ndarray:
        """The camera image (H, W) or (H, W, 3) for the displayed frame, float32."""
        cells = self.screen.placement.cell_means(self.screen.read_frame()).ravel()
        cells = self.display.observe(*frame_clock(self.screen), cells)
        repeat = self._repeat(pattern_index, half)
        rng = noise_generator(self.model, self.seed, pattern_index, half, repeat)
        return self._image(cells, rng)

    def measure_planes(self, tags):
        """One image per bit plane of the packed frame shown now (triggered at each plane's
        edge): ``tags`` holds (pattern index, half) per plane, None for a plane not read. An
        image's levels are a frame's of the same grid, its photons the plane's share. Returns a
        function that gives the images, as :meth:`SimPhotodiode.measure_planes`."""
        planes = dlp_planes(self.screen.read_packed_frame(), len(tags))
        share = self.planes.photon_share
        images = []
        for plane, tag in zip(planes, tags, strict=True):
            if tag is not None:
                cells = self.screen.placement.cell_means(plane).ravel()
                rng = noise_generator(self.model, self.seed, *tag)
                images.append(self._image(cells, rng, share))
        return lambda: images

    def _image(self, cells: np.ndarray, rng, share: float = 1.0) -> np.ndarray:
        """T l for the cells' light at this exposure, through the detector model."""
        cells = cells * self.exposure
        light = np.stack(
            [self.scene.render(cells, channel=c) for c in range(self.scene.channels)], axis=-1
        )
        image = self.model.reading(light, self.full_scale, rng, share)
        return image.reshape(self.shape).astype(np.float32)

    def set_exposure(self, multiplier: float) -> float:
        """Expose ``multiplier`` times as long: the light of every pixel scales, the ADC's
        full scale does not (so bright pixels saturate, as in exposure bracketing)."""
        self.exposure = float(multiplier)
        return self.exposure

    def ground_truth(self) -> dict[str, np.ndarray]:
        """The dual photograph (Tᵀ 1) per channel, for checking reconstructions."""
        duals = [self.scene.dual(channel=c) for c in range(self.scene.channels)]
        dual = np.stack(duals, axis=-1) if len(duals) > 1 else duals[0]
        return {"dual": dual.reshape(*self.scene.projector_shape, *dual.shape[1:])}

    def describe(self) -> dict:
        return {"kind": "sim-camera", "full_scale": self.full_scale}

    def close(self) -> None:
        """Nothing to release; present so simulated and real cameras close alike."""


def open_sim_camera(query: str, screen) -> SimCamera:
    """``camera://sim?scene=card&camera=128x128&blur=1&interreflection=0.1&colour=0&...``

    also ``scene=corner`` and ``subsurface=SHARE&subsurface_sigma=CELLS`` (see make_scene)."""
    params = parse_query(query)
    name = params.pop("scene", "card")
    if name not in SCENES:
        raise SimUrlError(f"camera://sim scene={name!r} is unknown; use one of {', '.join(SCENES)}")
    camera = _size(params.pop("camera", "128x128"))
    options = {}
    numbers = ("blur", "interreflection", "subsurface", "subsurface_sigma")
    for key in numbers:
        if key in params:
            options[key] = parse_number(params.pop(key), key, float, "camera://sim")
    colour = params.pop("colour", "0")
    if colour not in ("0", "1"):
        raise SimUrlError(f"camera://sim colour={colour!r} must be 0 or 1")
    model, seed = take_model(params, "camera://sim", REALISTIC_CAMERA)
    display = take_display(params, "camera://sim", parse_number, seed)
    planes = take_dlp(params, "camera://sim", screen)
    own = ("scene", "camera", *numbers, "colour", *DISPLAY_FIELDS, *PLANE_FIELDS)
    reject_unknown(params, "camera://sim", own)
    try:
        scene = make_scene(
            name,
            camera_shape=camera,
            projector_shape=screen.placement.grid_shape,
            colour=colour == "1",
            seed=seed,
            **options,
        )
    except ValueError as error:
        raise SimUrlError(f"camera://sim: {error}") from None
    return SimCamera(scene, screen, model, seed, display, planes)


def _size(text: str) -> tuple[int, int]:
    match = re.fullmatch(r"(\d+)x(\d+)", text)
    if match is None:
        raise SimUrlError(f"camera://sim camera={text!r} must be WIDTHxHEIGHT, e.g. 128x128")
    width, height = int(match.group(1)), int(match.group(2))
    if not (8 <= width <= 2048 and 8 <= height <= 2048):
        raise SimUrlError(f"camera://sim camera={text} must be 8..2048 on each side")
    return height, width
