"""The array module a reconstruction runs on: numpy on the CPU, CuPy on an NVIDIA GPU.

The batched solver is written once against an array module ``xp``; this picks it by device
name and moves results back to numpy.
"""

from typing import Any

import numpy as np

from dualpix.errors import DualpixError

DEVICES = ("cpu", "cuda")


def array_module(device: str) -> Any:
    """numpy for ``cpu``; CuPy for ``cuda``, if it is installed and sees a GPU."""
    if device == "cpu":
        return np
    if device != "cuda":
        raise DualpixError(f"unknown device {device!r}; use one of {', '.join(DEVICES)}")
    try:
        import cupy
    except ImportError:
        raise DualpixError(
            "--device cuda needs CuPy: pip install 'dualpix[cuda]' on a machine with an "
            "NVIDIA GPU, or use --device cpu"
        ) from None
    try:
        count = cupy.cuda.runtime.getDeviceCount()
    except cupy.cuda.runtime.CUDARuntimeError:
        count = 0
    if count == 0:
        raise DualpixError("--device cuda: CuPy finds no GPU; use --device cpu")
    return cupy


def to_host(array: Any) -> np.ndarray:
    """A numpy array from a numpy or CuPy one."""
    return array.get() if hasattr(array, "get") else np.asarray(array)
