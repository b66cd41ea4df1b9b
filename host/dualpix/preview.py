"""A live preview: the scan so far reconstructed every N patterns and written to a PNG.

It reconstructs what the file holds (flushed first), so the preview is exactly what
``dualpix reconstruct`` would give at that point. A camera's images are summed into one
detector, which makes the preview of a transport scan its dual photograph.
"""

from pathlib import Path

import numpy as np

from dualpix.errors import DualpixError


class Preview:
    """Reconstructs the completed patterns of ``writer`` into ``path`` when asked."""

    def __init__(self, path: Path, every: int):
        if every < 1:
            raise DualpixError(f"--preview {every} must be a pattern count of at least 1")
        if path.suffix.lower() != ".png":
            raise DualpixError(f"--preview-out {path}: the preview is a .png image")
        self.path = path
        self.every = every
        self.updates = 0

    def due(self, completed: int) -> bool:
        return completed % self.every == 0

    def update(self, writer) -> None:
        from dualpix.images import save_image
        from dualpix.reconstruct import SinglePixelSettings, reconstruct_single_pixel

        writer.flush()
        acquisition = writer.snapshot()
        m = acquisition.completed
        for name in ("positive", "negative"):
            values = getattr(acquisition, name).reshape(m, -1).sum(axis=1, dtype=np.float64)
            setattr(acquisition, name, values.astype(np.float32))
        acquisition.mode = "single-pixel"
        h, w = acquisition.pattern_shape
        basis = None if h % 2 == 0 and w % 2 == 0 else "identity"
        settings = SinglePixelSettings(solver="romp", basis=basis)
        result = reconstruct_single_pixel(acquisition, settings)
        save_image(self.path, result.image)
        self.updates += 1
