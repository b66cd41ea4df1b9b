"""A virtual screen: how a virtual board sees what the host's offscreen projector shows.

The virtual board picks a unique screen name and announces it in its INFO text
(``screen=NAME``). A host that meets such a board attaches a ``ScreenPublisher`` to its
offscreen projector, which then writes every rendered frame into a small POSIX shared-memory
segment of that name; the board's ``ScreenReader`` reads the frame when a MEASURE begins. This
module is the one definition of the segment's layout, used by both ends.

Layout (little-endian), a 72-byte header and then the frame as float32, row 0 at the top,
exactly what ``OffscreenProjector.read_frame()`` returned::

    offset  type     field
    0       8 bytes  magic b"DPXSCRN2"
    8       uint64   lock: odd while a frame is being written (a sequence lock)
    16      uint64   frame number: the projector's frames_shown for this frame
    24      uint32   state: 1 open, 2 closed (the host has gone; readers re-attach)
    28      uint32   frame height, frame width, grid height, grid width,
                     region x, region y, cell (the projector's Placement), host pid
    60      uint32   planes: 0 for grey frames, else the bit planes per packed video frame
    64      float32  video frames per second of a bit-plane projector (its clock; 60 without)
    68      4 bytes  zero
    72      float32  frame height x frame width values: grey levels in [0, 1], or with planes
                     each pixel's RGB bytes as one integer R + 256 G + 65536 B (exact in
                     float32: 24 bits), the video frame a DLP unpacks into its planes

A reader copies the frame and re-reads the lock; a changed or odd lock means the host was
writing, and the copy is taken again. The frame number lets the board check that each new
(pattern, half) it is asked to measure comes with a newly shown frame.
"""

import os
import secrets
import struct

import numpy as np

MAGIC = b"DPXSCRN2"
HEADER = struct.Struct("<8sQQIIIIIIIIIIf4x")
HEADER_SIZE = 72
DEFAULT_RATE = 60.0
"""a bit-plane projector's video rate when its spec has no clock= (HDMI's usual 60 Hz)"""
LOCK_AT = 8
FRAME_NO_AT = 16
STATE_AT = 24
STATE_OPEN = 1
STATE_CLOSED = 2
_SHM_DIR = "/dev/shm" if os.path.isdir("/dev/shm") else None
"""Where Linux shows POSIX shared memory; elsewhere the reader just tries to open it."""
READ_TRIES = 1000
"""Sequence-lock retries before a reader gives up on a frame (the host writes in microseconds)."""


def new_screen_name() -> str:
    """A name no other run uses: the board's pid and 32 random bits (short enough for macOS)."""
    return f"dpx-{os.getpid()}-{secrets.token_hex(4)}"


class ScreenGeometry:
    """Where the pattern grid lies in the frame: the parts of the host's Placement a simulated
    photodiode needs (the simulator never imports the host)."""

    def __init__(self, frame_shape, grid_shape, x, y, cell, planes=0, rate=0.0):
        self.frame_shape = tuple(int(v) for v in frame_shape)
        self.grid_shape = tuple(int(v) for v in grid_shape)
        self.x = int(x)
        self.y = int(y)
        self.cell = int(cell)
        self.planes = int(planes)
        """bit planes per packed video frame; 0: grey frames"""
        self.rate = float(rate)
        """video frames per second of a bit-plane screen"""

    @property
    def region(self) -> tuple[int, int, int, int]:
        gh, gw = self.grid_shape
        return self.x, self.y, gw * self.cell, gh * self.cell

    def cell_means(self, frame: np.ndarray) -> np.ndarray:
        x, y, rw, rh = self.region
        gh, gw = self.grid_shape
        region = np.asarray(frame, dtype=np.float64)[y : y + rh, x : x + rw]
        return region.reshape(gh, self.cell, gw, self.cell).mean(axis=(1, 3))

    def key(self) -> tuple:
        return (
            *self.frame_shape,
            *self.grid_shape,
            self.x,
            self.y,
            self.cell,
            self.planes,
            self.rate,
        )

    def __eq__(self, other) -> bool:
        return isinstance(other, ScreenGeometry) and self.key() == other.key()

    def __hash__(self) -> int:
        return hash(self.key())


def _segment_size(frame_shape) -> int:
    return HEADER_SIZE + 4 * int(frame_shape[0]) * int(frame_shape[1])


class _Mapping:
    """A shared-memory segment opened for reading without Python's resource tracker, which
    would otherwise unlink the host's segment when the board exits (Python < 3.13)."""

    def __init__(self, name: str):
        self._shm = None
        self._mmap = None
        try:
            from multiprocessing.shared_memory import SharedMemory

            self._shm = SharedMemory(name=name, track=False)  # Python 3.13+
            self.buf = self._shm.buf
            return
        except TypeError:
            pass
        if os.name != "posix":
            from multiprocessing.shared_memory import SharedMemory

            self._shm = SharedMemory(name=name)  # no resource tracker on Windows
            self.buf = self._shm.buf
            return
        import _posixshmem
        import mmap

        fd = _posixshmem.shm_open("/" + name, os.O_RDWR, mode=0o600)
        try:
            size = os.fstat(fd).st_size
            if size < HEADER_SIZE:
                raise FileNotFoundError(name)
            self._mmap = mmap.mmap(fd, size)
        finally:
            os.close(fd)
        self.buf = memoryview(self._mmap)

    def close(self) -> None:
        self.buf.release()
        if self._shm is not None:
            self._shm.close()
        if self._mmap is not None:
            self._mmap.close()


class ScreenPublisher:
    """The host's end: creates the segment for ``placement`` and writes frames into it.

    ``publish(projector)`` is the offscreen projector's publish hook: it reads the frame just
    rendered and writes it with the projector's frame count.
    """

    def __init__(self, name: str, placement, planes: int = 0, rate: float = 0.0):
        from multiprocessing.shared_memory import SharedMemory

        self.name = name
        self.geometry = ScreenGeometry(
            placement.frame_shape,
            placement.grid_shape,
            placement.x,
            placement.y,
            placement.cell,
            planes,
            (rate or DEFAULT_RATE) if planes else 0.0,
        )
        size = _segment_size(self.geometry.frame_shape)
        try:
            self._shm = SharedMemory(name=name, create=True, size=size)
        except FileExistsError:  # left by a host that was killed: take the name over
            stale = SharedMemory(name=name)
            if stale.size >= HEADER_SIZE:  # readers still attached to it let go
                struct.pack_into("<I", stale.buf, STATE_AT, STATE_CLOSED)
            stale.close()
            stale.unlink()
            self._shm = SharedMemory(name=name, create=True, size=size)
        g = self.geometry
        HEADER.pack_into(
            self._shm.buf,
            0,
            MAGIC,
            0,
            0,
            STATE_OPEN,
            *g.frame_shape,
            *g.grid_shape,
            g.x,
            g.y,
            g.cell,
            os.getpid(),
            g.planes,
            g.rate,
        )
        self._frame = np.ndarray(
            g.frame_shape, dtype=np.float32, buffer=self._shm.buf, offset=HEADER_SIZE
        )
        self._lock = 0
        self.frames = 0

    def publish(self, projector) -> None:
        if self.geometry.planes:
            self.write(rgb_words(projector.read_packed_frame()), projector.frames_shown)
        else:
            self.write(projector.read_frame(), projector.frames_shown)

    def write(self, frame: np.ndarray, frame_no: int) -> None:
        buf = self._shm.buf
        self._lock += 1
        struct.pack_into("<Q", buf, LOCK_AT, self._lock)
        np.copyto(self._frame, frame, casting="same_kind")
        struct.pack_into("<Q", buf, FRAME_NO_AT, int(frame_no))
        self._lock += 1
        struct.pack_into("<Q", buf, LOCK_AT, self._lock)
        self.frames += 1

    def close(self) -> None:
        """Tell readers the screen is gone, then remove it."""
        if self._shm is None:
            return
        struct.pack_into("<I", self._shm.buf, STATE_AT, STATE_CLOSED)
        del self._frame
        self._shm.close()
        try:
            self._shm.unlink()
        except FileNotFoundError:
            pass
        self._shm = None


class ScreenReader:
    """The board's end: attaches to the screen by name whenever a host has published it."""

    def __init__(self, name: str):
        self.name = name
        self.geometry: ScreenGeometry | None = None
        self._map = None
        self._view = None
        self._copy = None
        self._inode = None
        self._host = None

    @property
    def attached(self) -> bool:
        return self._map is not None

    def _path(self) -> str | None:
        return os.path.join(_SHM_DIR, self.name) if _SHM_DIR is not None else None

    def _gone(self) -> bool:
        """Whether the attached segment is no longer the host's screen: closed, or orphaned by
        a host that was killed (its name removed or taken by a new segment)."""
        if self._state() == STATE_CLOSED:
            return True
        path = self._path()
        if path is not None:
            try:
                return os.stat(path).st_ino != self._inode
            except FileNotFoundError:
                return True
        try:
            os.kill(self._host, 0)
        except ProcessLookupError:
            return True
        except OSError:
            pass
        return False

    def refresh(self) -> bool:
        """Attach, or re-attach when the host's screen went away or was replaced; True when
        the screen changed (attached, detached, a new host), so the caller rebuilds what
        depends on its geometry."""
        changed = False
        if self._map is not None and self._gone():
            self._detach()
            self.geometry = None
            changed = True
        if self._map is None:
            path = self._path()
            if path is not None and not os.path.exists(path):
                changed = changed or self.geometry is not None  # a cheap check per request
                self.geometry = None
                return changed
            try:
                mapping = _Mapping(self.name)
            except (FileNotFoundError, OSError, ValueError):
                changed = changed or self.geometry is not None
                self.geometry = None
                return changed
            header = HEADER.unpack_from(mapping.buf, 0)
            fh, fw, gh, gw, x, y, cell = header[4:11]
            planes, rate = header[12:14]
            if (
                header[0] != MAGIC
                or header[3] != STATE_OPEN
                or len(mapping.buf) < _segment_size((fh, fw))
            ):
                mapping.close()
                return changed
            geometry = ScreenGeometry((fh, fw), (gh, gw), x, y, cell, planes, rate)
            try:
                self._inode = os.stat(path).st_ino if path is not None else None
            except FileNotFoundError:
                mapping.close()
                return changed
            self._host = header[11]
            self._map = mapping
            self._view = np.ndarray(
                (fh, fw), dtype=np.float32, buffer=mapping.buf, offset=HEADER_SIZE
            )
            self._copy = np.empty((fh, fw), dtype=np.float32)
            self.geometry = geometry
            return True
        return changed

    def _state(self) -> int:
        return struct.unpack_from("<I", self._map.buf, STATE_AT)[0]

    def read(self) -> tuple[int, np.ndarray] | None:
        """(frame number, the frame) as the host last wrote it, or None with no screen.

        The array is reused by the next read; copy it to keep it.
        """
        if self._map is None:
            return None
        buf = self._map.buf
        for _ in range(READ_TRIES):
            before = struct.unpack_from("<Q", buf, LOCK_AT)[0]
            if before & 1:
                continue
            np.copyto(self._copy, self._view)
            frame_no = struct.unpack_from("<Q", buf, FRAME_NO_AT)[0]
            if struct.unpack_from("<Q", buf, LOCK_AT)[0] == before:
                return frame_no, self._copy
        return None

    def frame_number(self) -> int | None:
        """The number of the frame the host last wrote (without copying the frame), or None
        with no screen: how the board's trigger input sees the projector's frame sync."""
        if self._map is None:
            return None
        return struct.unpack_from("<Q", self._map.buf, FRAME_NO_AT)[0]

    def _detach(self) -> None:
        self._view = None
        self._copy = None
        mapping, self._map = self._map, None
        mapping.close()

    def close(self) -> None:
        if self._map is not None:
            self._detach()


def rgb_words(frame: np.ndarray) -> np.ndarray:
    """An (h, w, 3) uint8 RGB frame as one float32 per pixel, R + 256 G + 65536 B."""
    rgb = frame.astype(np.uint32)
    return (rgb[..., 0] | rgb[..., 1] << 8 | rgb[..., 2] << 16).astype(np.float32)


def word_rgb(words: np.ndarray) -> np.ndarray:
    """The inverse of :func:`rgb_words`."""
    return words.astype("<u4").view(np.uint8).reshape(*words.shape, 4)[..., :3]
