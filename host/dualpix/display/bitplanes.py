"""Bit-plane frames: the order in which a DLP controller's video pattern mode shows the 24 bits
of a video frame as binary patterns, defined once, in plain numpy (the projector's shader, the
tests and the simulator use it).

TI's DLPC350 Programmer's Guide (DLPU010G, Table 2-70 "Pattern Number Mapping", under the
Pattern Display LUT Definition) numbers the 1-bit patterns 0-7 = G0-G7, 8-15 = R0-R7,
16-23 = B0-B7, bit 0 the least significant bit of its colour; docs/projector.md gives the sources
and what could not be verified (the DLPC3478's order is assumed to be the same).
"""

import numpy as np

from dualpix.errors import DualpixError

MAX_PLANES = 24
RGB = {"r": 0, "g": 1, "b": 2}
"""index of each colour in an RGB pixel (the order the frame is read back in)"""
PLANE_BITS: tuple[tuple[int, int], ...] = tuple(
    (RGB[colour], bit) for colour in "grb" for bit in range(8)
)
"""plane i -> (RGB channel index, bit in that channel's byte): G0..G7, R0..R7, B0..B7"""


def plane_names(count: int = MAX_PLANES) -> list[str]:
    """``['G0', 'G1', …]``: TI's name of each plane, for messages and docs."""
    names = {index: colour.upper() for colour, index in RGB.items()}
    return [f"{names[channel]}{bit}" for channel, bit in PLANE_BITS[:count]]


def _stack(planes) -> np.ndarray:
    stack = np.asarray(planes)
    if stack.ndim != 3 or not (1 <= stack.shape[0] <= MAX_PLANES):
        raise DualpixError(
            f"bit planes of shape {stack.shape}: need 1..{MAX_PLANES} frames of one 2-D shape"
        )
    if stack.dtype != bool and stack.size and (stack.min() < 0 or stack.max() > 1):
        raise DualpixError("bit planes must hold only 0 and 1 (the halves of a pattern)")
    return stack


def pack_planes(planes) -> np.ndarray:
    """``planes`` ((N, h, w) of 0/1, N ≤ 24) as one (h, w, 3) uint8 RGB frame: plane i in bit
    ``PLANE_BITS[i]``; the bits of planes past N are 0."""
    stack = _stack(planes).astype(np.uint8)
    channels = np.zeros((3, *stack.shape[1:]), np.uint8)  # one contiguous byte plane each
    for plane, (channel, bit) in zip(stack, PLANE_BITS, strict=False):
        channels[channel] |= plane << np.uint8(bit)
    return np.ascontiguousarray(np.moveaxis(channels, 0, 2))


def unpack_planes(frame, count: int = MAX_PLANES) -> np.ndarray:
    """The first ``count`` planes of an (h, w, 3) uint8 RGB frame, (count, h, w) uint8 of 0/1:
    the inverse of :func:`pack_planes`."""
    frame = np.asarray(frame)
    if frame.ndim != 3 or frame.shape[2] != 3 or frame.dtype != np.uint8:
        raise DualpixError(
            f"a packed frame is (height, width, 3) uint8 RGB, not {frame.shape} {frame.dtype}"
        )
    if not (1 <= count <= MAX_PLANES):
        raise DualpixError(f"bit-plane count {count} must be 1..{MAX_PLANES}")
    bits = np.unpackbits(frame, axis=2, bitorder="little")  # channel c, bit b at 8 c + b
    order = [8 * channel + bit for channel, bit in PLANE_BITS[:count]]
    return np.ascontiguousarray(np.moveaxis(bits[..., order], 2, 0))
