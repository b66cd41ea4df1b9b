"""Structured validation patterns: any images in a folder, as grey light on the pattern grid.

Random halves hide errors in the mean and the low frequencies; a photograph, half planes, a
spot or a checker relit from T is what users look at. ``scan transport --validation-patterns
DIR`` measures each as a held-out frame. Everything is checked here, before anything is shown.
"""

from pathlib import Path

import numpy as np

from dualpix.errors import DualpixError
from dualpix.io.images import load_image

SUFFIXES = (".png", ".tif", ".tiff", ".npy")
"""what :func:`dualpix.io.images.load_image` reads"""
MAX_STRUCTURED = 256
"""more would be a scan of its own: hold out random patterns with --validation instead"""


def load_structured_patterns(
    folder: str | Path, grid_shape: tuple[int, int]
) -> tuple[list[str], np.ndarray]:
    """The folder's images in name order: their names (file stems) and (S, h, w) float32 light
    values in [0, 1]; a colour image counts by its mean over channels (light is intensity)."""
    folder = Path(folder)
    option = "--validation-patterns"
    if not folder.is_dir():
        raise DualpixError(f"{option} {folder}: no such folder; give a folder of images")
    files = sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in SUFFIXES)
    if not files:
        raise DualpixError(
            f"{option} {folder}: no images in it ({', '.join(SUFFIXES)}); put the patterns "
            "to validate with there"
        )
    if len(files) > MAX_STRUCTURED:
        raise DualpixError(
            f"{option} {folder}: {len(files)} images, more than {MAX_STRUCTURED}; keep a few "
            "structured patterns and hold out random ones with --validation"
        )
    h, w = grid_shape
    patterns = np.empty((len(files), h, w), dtype=np.float32)
    for index, path in enumerate(files):
        image = load_image(path)
        if image.shape[:2] != (h, w):
            raise DualpixError(
                f"{option}: {path} is {image.shape[1]}x{image.shape[0]}, not the pattern grid's "
                f"{w}x{h}; resize it to the grid (--size)"
            )
        grey = image.mean(axis=-1) if image.ndim == 3 else image
        if grey.min() < 0 or grey.max() > 1:
            raise DualpixError(
                f"{option}: {path} holds values {grey.min():g}..{grey.max():g}, outside the "
                "light levels 0..1 a projector shows; scale it into 0..1"
            )
        if grey.max() == 0:
            raise DualpixError(
                f"{option}: {path} is black (every value 0): it lights nothing to compare "
                "with; remove it"
            )
        patterns[index] = grey
    names = [path.stem for path in files]
    if len(set(names)) != len(names):
        raise DualpixError(
            f"{option} {folder}: two images share a name but for their suffix; rename one"
        )
    return names, patterns
