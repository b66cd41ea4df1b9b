"""The noise level of a scan, estimated from the scan itself.

y₊ + y₋ is the flood-lit value: the same for every pattern but for noise, and that noise has
the same variance as the noise of y₊ − y₋ (the two halves' noises are independent). So the
spread of y₊ + y₋ over the patterns measures the noise the reconstruction must not fit.
Successive differences cancel slow drift of the light source.
"""

import numpy as np

COLUMNS = 4096
"""sensor values taken at a time: their float64 temporaries stay a few MiB per pattern row
instead of several times the whole scan (the same bits: each value's sum runs over the
patterns alone)"""


def differential_noise(positive: np.ndarray, negative: np.ndarray) -> np.ndarray:
    """Standard deviation of the noise of y₊ − y₋, per sensor value (pixel, channel).

    With fewer than two patterns nothing can be said and the noise is taken as zero.
    """
    positive, negative = np.asarray(positive), np.asarray(negative)
    if len(positive) < 2:
        return np.zeros(positive.shape[1:])
    count = len(positive)
    up, down = positive.reshape(count, -1), negative.reshape(count, -1)
    noise = np.empty(up.shape[1])
    for first in range(0, up.shape[1], COLUMNS):
        columns = slice(first, first + COLUMNS)
        flood = up[:, columns].astype(np.float64) + down[:, columns]
        steps = np.diff(flood, axis=0)
        noise[columns] = np.sqrt(np.mean(steps**2, axis=0) / 2.0)
    return noise.reshape(positive.shape[1:])
