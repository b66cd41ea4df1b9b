"""Test images shipped in packages, and exact single-pixel scans of them, for the benchmarks."""

from pathlib import Path

import numpy as np

from dualpix.io.acquisition_writer import AcquisitionWriter
from dualpix.patterns import PatternSet, halves
from dualpix.reconstruction.operators import make_basis

IMAGES = ("camera", "ascent", "aero")
"""scikit-image's camera; PyWavelets' ascent and aero: the images of the quality table"""
MORE_IMAGES = ("astronaut", "coffee", "chelsea", "brick", "grass")
"""more of scikit-image's natural images (colour ones in grey): portraits, objects, textures"""


def package_image(name: str, size: int) -> np.ndarray:
    """Floats in [0, 1], centre-cropped square, resized with anti-aliasing."""
    from skimage import color, data, transform

    if name in ("ascent", "aero"):
        import pywt.data

        image = np.asarray(getattr(pywt.data, name)(), dtype=np.float64) / 255.0
    else:
        image = getattr(data, name)()
        image = color.rgb2gray(image) if image.ndim == 3 else image.astype(np.float64) / 255.0
    side = min(image.shape)
    top, left = (image.shape[0] - side) // 2, (image.shape[1] - side) // 2
    square = image[top : top + side, left : left + side]
    return transform.resize(square, (size, size), anti_aliasing=True)


def write_scan(
    path: Path,
    image: np.ndarray,
    count: int,
    seed: int = 1,
    noise: float = 0.0,
    family: str = "bernoulli",
    **options,
) -> np.ndarray:
    """An acquisition file of ``image`` with ``count`` patterns of ``family`` (``options``:
    the family's order or share), Gaussian reading noise of σ ``noise`` (seeded); returns
    the ±1 patterns."""
    shape = image.shape
    patterns = PatternSet(family, shape, count, seed, **options)
    signs = patterns.signs()
    x = image.ravel()
    rng = np.random.default_rng([seed, count])
    with AcquisitionWriter(path, "single-pixel", shape, seed, patterns) as writer:
        writer.write_dataset("dark", np.float32(0.0))
        for row in signs:
            up, down = halves(row, shape)
            jitter = rng.normal(0.0, noise, 2) if noise else (0.0, 0.0)
            writer.append(
                np.float32(up.ravel() @ x + jitter[0]), np.float32(down.ravel() @ x + jitter[1])
            )
    return signs


def best_terms(image: np.ndarray, terms: int) -> np.ndarray:
    """The best ``terms``-term DB8 approximation of ``image``: an oracle, not a method."""
    basis = make_basis("db8", image.shape)
    coefficients = basis.forward(image.ravel())
    keep = np.argsort(-np.abs(coefficients))[:terms]
    sparse = np.zeros_like(coefficients)
    sparse[keep] = coefficients[keep]
    return basis.adjoint(sparse).reshape(image.shape)
