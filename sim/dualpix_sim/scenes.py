"""Scenes: reflectance images, from a few images shipped with PyWavelets or any image file."""

from pathlib import Path

import numpy as np

BUILTIN_SCENES = ("camera", "ascent", "aero")


class SceneError(ValueError):
    """A scene that cannot be loaded; the message says which and what to do instead."""


CHANNELS = ("r", "g", "b")


def load_scene(name_or_path: str, channel: str | None = None) -> np.ndarray:
    """A reflectance image as float64 in [0, 1]: a built-in name or an image file path.

    Grey by default; ``channel`` (r, g or b) takes one colour plane instead, which is what a
    photodiode sees when the projector shows only that channel (the built-in scenes are grey,
    so every plane of them is the grey image).
    """
    if channel is not None and channel not in CHANNELS:
        raise SceneError(f"channel={channel!r} is unknown; use channel=r, g or b")
    if name_or_path in BUILTIN_SCENES:
        import pywt.data

        pixels = np.asarray(getattr(pywt.data, name_or_path)(), dtype=np.float64)
        return pixels / 255.0
    path = Path(name_or_path)
    if not path.is_file():
        raise SceneError(
            f"scene {name_or_path!r} is neither a file nor a built-in scene "
            f"({', '.join(BUILTIN_SCENES)})"
        )
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as picture:
            if picture.mode == "F":
                return np.clip(np.asarray(picture, dtype=np.float64), 0.0, 1.0)
            if picture.mode.startswith("I;16"):
                return np.asarray(picture, dtype=np.float64) / 65535.0
            if channel is not None:
                plane = np.asarray(picture.convert("RGB"))[..., CHANNELS.index(channel)]
                return plane.astype(np.float64) / 255.0
            return np.asarray(picture.convert("L"), dtype=np.float64) / 255.0
    except (UnidentifiedImageError, OSError):
        raise SceneError(f"scene {path} is not a readable image; use PNG, TIFF or JPEG") from None


def fit_to_region(scene: np.ndarray, width: int, height: int) -> np.ndarray:
    """Centre-crop ``scene`` to the region's aspect and resample it to (height, width).

    Area-averaging (Pillow's box filter) keeps fine detail's mean right, which is what a
    photodiode integrating over a pattern pixel would see.
    """
    from PIL import Image

    h, w = scene.shape
    target = width / height
    if w / h > target:
        crop = round(h * target)
        scene = scene[:, (w - crop) // 2 : (w - crop) // 2 + crop]
    else:
        crop = round(w / target)
        scene = scene[(h - crop) // 2 : (h - crop) // 2 + crop, :]
    picture = Image.fromarray(scene.astype(np.float32), mode="F")
    resized = picture.resize((width, height), Image.Resampling.BOX)
    return np.clip(np.asarray(resized, dtype=np.float64), 0.0, 1.0)
