"""Noise-free transport scans of a known T, written straight into an acquisition file: the
camera image under each half is T times that half (no projector, no camera)."""

from pathlib import Path

import numpy as np

from dualpix.io.acquisition_writer import AcquisitionWriter
from dualpix.patterns import bernoulli_signs, halves, pack_signs


def known_transport_scan(
    path: Path,
    truth: np.ndarray,
    grid: tuple[int, int],
    camera_shape: tuple[int, int],
    patterns: int,
    held_out: int,
    seed: int,
) -> Path:
    """``patterns`` Bernoulli patterns and ``held_out`` validation patterns through ``truth``
    (camera pixels x cells), a zero dark frame; the path."""
    signs = bernoulli_signs(seed, grid, patterns)
    extra = bernoulli_signs(seed, grid, held_out, start=patterns)
    with AcquisitionWriter(
        path,
        "transport",
        grid,
        seed,
        pack_signs(signs),
        measurement_shape=camera_shape,
        validation_patterns=pack_signs(extra),
    ) as writer:
        writer.write_dataset("dark", np.zeros(camera_shape, np.float32))
        for rows, append in ((signs, writer.append), (extra, writer.append_validation)):
            for row in rows:
                up, down = halves(row, grid)
                append(
                    (truth @ up.ravel()).reshape(camera_shape).astype(np.float32),
                    (truth @ down.ravel()).reshape(camera_shape).astype(np.float32),
                )
    return path
