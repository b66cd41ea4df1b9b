"""Writing the HDF5 acquisition file as a scan goes, so that nothing it counts is ever lost.

The file is laid out whole when it is created: every pattern and every measurement row,
allocated and filled with NaN then, so a disk that fills up later (another program writing)
cannot stop the scan: its writes only overwrite space the file already holds. Measurements are
buffered and written at least every 64 patterns and every second; each batch is written,
flushed and fsynced before ``completed`` is raised, so ``completed`` never counts a row that is
not on disk. A write that fails all the same (an I/O error, a disk unplugged, a filesystem that
copies on write) stops the scan with one line that says how many patterns are safe and how to
resume.
"""

import errno
import os
import shutil
import time
from pathlib import Path

import numpy as np

from dualpix.errors import DualpixError
from dualpix.io.acquisition_file import (
    FORMAT,
    HALVES,
    MODES,
    STRUCTURED_FRAMES,
    VERSION,
    Acquisition,
    read_header,
    regenerated_mismatch,
    structured_parts,
    text,
)
from dualpix.io.limits import byte_size
from dualpix.patterns import PatternSet

FLUSH_PATTERNS = 64
FLUSH_SECONDS = 1.0
CHUNK_BYTES = 4 << 20
OVERHEAD_BYTES = 256 << 10
"""room for HDF5's own structures, attributes and the extra datasets in a new file"""


def planned_bytes(rows: int, pattern_pixels: int, measurement_shape: tuple[int, ...]) -> int:
    """Disk space a scan file of ``rows`` patterns (scan and held-out) takes: the packed
    patterns and both halves as float32."""
    values = int(np.prod(measurement_shape, dtype=np.int64))
    return rows * ((pattern_pixels + 7) // 8 + 8 * values) + OVERHEAD_BYTES


def check_free_space(path: Path, needed: int) -> None:
    """Refuse a scan whose file cannot fit where it is to be written."""
    free = shutil.disk_usage(path.parent).free
    if needed > free:
        raise DualpixError(
            f"{path}: this scan needs {byte_size(needed)} on disk and {path.parent} has "
            f"{byte_size(free)} free; free space, write elsewhere or scan fewer patterns"
        )


class _Series:
    """One set of patterns with both halves measured in order: the scan's or the validation's."""

    def __init__(self, group, completed: int | None = None, frames: tuple[str, ...] = HALVES):
        self.group = group
        self.frames = frames
        """the datasets each pattern fills: both halves, or a structured pattern's image"""
        self.count = len(group["patterns"])
        self.shape = group[frames[0]].shape[1:]
        """one measurement's shape (looked up once: an h5py lookup per pattern is slow)"""
        self.completed = int(group.attrs["completed"]) if completed is None else completed
        self.pending: list[tuple[np.ndarray, ...]] = []

    @classmethod
    def create(cls, group, rows: "PatternSet | np.ndarray", measurement_shape: tuple[int, ...]):
        """Lay out a new series: its patterns (written a block at a time) and both halves, full
        size, allocated now and NaN until measured."""
        count = rows.count if isinstance(rows, PatternSet) else len(rows)
        group.attrs["completed"] = 0
        if isinstance(rows, PatternSet):
            patterns = group.create_dataset(
                "patterns", shape=(count, rows.packed_width), dtype=np.uint8
            )
            first = 0
            for block in rows.packed_blocks():
                patterns[first : first + len(block)] = block
                first += len(block)
        else:
            group.create_dataset("patterns", data=rows, dtype=np.uint8)
        _allocate(group, HALVES, count, measurement_shape)
        return cls(group)

    @classmethod
    def create_structured(cls, group, names: list[str], levels: np.ndarray, measurement_shape):
        """Lay out the structured patterns: their grey levels and names now, one image each,
        allocated now and NaN until measured."""
        group.attrs["completed"] = 0
        group.create_dataset("patterns", data=np.asarray(levels, dtype=np.float32))
        group.create_dataset("names", data=np.array([_fixed(n) for n in names]))
        _allocate(group, STRUCTURED_FRAMES, len(names), measurement_shape)
        return cls(group, frames=STRUCTURED_FRAMES)

    def append(self, *measured) -> None:
        if self.completed + len(self.pending) >= self.count:
            kind = {"/": "", "/validation": "validation "}.get(self.group.name, "structured ")
            raise DualpixError(
                f"{self.group.file.filename}: all {self.count} planned {kind}patterns already "
                "measured"
            )
        halves = tuple(np.asarray(value) for value in measured)
        expected = self.shape
        for half in halves:
            if half.shape != expected:
                raise DualpixError(
                    f"{self.group.file.filename}: a measurement of shape {half.shape} does not "
                    f"fit this scan's {expected}; every image must have the same size"
                )
        self.pending.append(halves)

    def write(self, sync) -> None:
        """Write pending measurements, flush and fsync them, and only then count them."""
        if not self.pending:
            return
        start, stop = self.completed, self.completed + len(self.pending)
        for index, name in enumerate(self.frames):
            self.group[name][start:stop] = np.stack([row[index] for row in self.pending])
        sync()
        self.group.attrs["completed"] = stop
        self.completed = stop
        self.pending.clear()


class AcquisitionWriter:
    """Creates an acquisition file and appends measurements in pattern order.

    ``validation_patterns`` (like the scan's: packed rows, or ``PatternSet`` generated a block
    at a time) go to ``validation/``: held-out patterns measured the same way that
    reconstruction never uses. ``structured`` (names and (S, h, w) grey levels) go to
    ``validation/structured/``: one image per pattern, measured after all the others.
    """

    def __init__(
        self,
        path: str | Path,
        mode: str,
        pattern_shape: tuple[int, int],
        seed: int,
        packed_patterns: "PatternSet | np.ndarray",
        measurement_shape: tuple[int, ...] = (),
        attrs: dict | None = None,
        validation_patterns: "PatternSet | np.ndarray | None" = None,
        structured: tuple[list[str], np.ndarray] | None = None,
    ):
        import h5py

        if mode not in MODES:
            raise DualpixError(f"unknown mode {mode!r}; use one of {', '.join(MODES)}")
        self.path = Path(path)
        self.mode = mode
        self.measurement_shape = tuple(measurement_shape)
        self._failed: str | None = None
        self.repaired: list[str] = []
        """what ``reopen`` found wrong in the file and set right"""
        try:
            self._file = h5py.File(self.path, "w")
        except OSError as error:
            raise DualpixError(f"cannot create {self.path}: {_reason(error)}") from None
        try:
            root = self._file.attrs
            root["format"] = _fixed(FORMAT)
            root["version"] = VERSION
            root["mode"] = _fixed(mode)
            described = (
                packed_patterns.attributes()
                if isinstance(packed_patterns, PatternSet)
                else {"pattern_kind": "bernoulli", "seed": int(seed)}
            )
            for key, value in described.items():
                root[key] = _fixed(value) if isinstance(value, str) else value
            root["pattern_shape"] = np.asarray(pattern_shape, dtype=np.int64)
            for key, value in (attrs or {}).items():
                root[key] = _fixed(value) if isinstance(value, str) else value
            self._main = _Series.create(self._file, packed_patterns, self.measurement_shape)
            root["count"] = self._main.count
            self._validation = None
            held_out = validation_patterns
            if held_out is not None and (_count(held_out) > 0):
                group = self._file.create_group("validation")
                self._validation = _Series.create(group, held_out, self.measurement_shape)
            self._structured = None
            if structured is not None and len(structured[0]):
                group = self._file.require_group("validation")
                group.attrs.setdefault("completed", 0)  # no random held-out rows: none done
                self._structured = _Series.create_structured(
                    group.create_group("structured"), *structured, self.measurement_shape
                )
            self._sync()
        except OSError as error:
            self._abandon()
            self.path.unlink(missing_ok=True)  # laid out, never measured into
            raise DualpixError(
                f"cannot create {self.path}: {_reason(error)}; free space or write elsewhere"
            ) from None
        self._last_flush = time.monotonic()

    @classmethod
    def reopen(cls, path: str | Path) -> "AcquisitionWriter":
        """An existing acquisition file, checked, to go on appending after its last completed
        pattern.

        Rows past ``completed`` (written but never counted, as after a kill) are measured again
        and overwritten, so a resumed scan has no gap and no duplicate. A file whose
        ``completed`` counts rows that hold no data (written by a writer that did not sync)
        is repaired by lowering it to the first such row; ``repaired`` says so.
        """
        import h5py

        path = Path(path)
        header = read_header(path)  # the attributes, checked
        writer = cls.__new__(cls)
        writer.path, writer.mode, writer._failed = path, header.mode, None
        try:
            writer._file = h5py.File(path, "r+")
        except OSError as error:
            raise DualpixError(
                f"{path}: cannot reopen it to resume ({_reason(error)}); is another scan "
                "writing it?"
            ) from None
        try:
            writer.repaired = []
            writer._main = writer._checked_series(writer._file, header.count, header.completed)
            group = writer._file.get("validation")
            writer._validation = writer._structured = None
            if isinstance(group, h5py.Group):
                if "patterns" in group or "structured" not in group:
                    done = _stored_completed(group)
                    writer._validation = writer._checked_series(group, header.validation, done)
                structured = group.get("structured")
                if isinstance(structured, h5py.Group):
                    writer._structured = writer._checked_structured(structured, header)
            writer._check_rows(header)
        except DualpixError:
            writer._file.close()
            raise
        writer.measurement_shape = writer._main.group["positive"].shape[1:]
        writer._last_flush = time.monotonic()
        return writer

    def _checked_series(self, group, count: int, completed: int, frames=HALVES) -> _Series:
        """A series whose datasets agree with its attributes; ``completed`` lowered to its
        first row that holds no data."""
        import h5py

        where = f"{group.name.strip('/')}/" if group.name != "/" else ""
        for name in ("patterns", *frames):
            if not isinstance(group.get(name), h5py.Dataset):
                raise DualpixError(f"{self.path}: {where}{name} is missing; not a resumable scan")
        lengths = {
            name: group[name].shape[0] if group[name].ndim else -1 for name in ("patterns", *frames)
        }
        if set(lengths.values()) != {count}:
            raise DualpixError(
                f"{self.path}: {where}count is {count} but its datasets hold "
                f"{', '.join(f'{n} {v}' for n, v in lengths.items())} rows; not resumable"
            )
        if not 0 <= completed <= count:
            raise DualpixError(
                f"{self.path}: {where}completed is {completed}, outside 0..{count}; not resumable"
            )
        if len({group[name].shape for name in frames}) != 1:
            raise DualpixError(f"{self.path}: {where}positive and negative differ in shape")
        written = _written_rows(group, completed, frames)
        if written < completed:
            group.attrs["completed"] = written
            self.repaired.append(
                f"{where}completed lowered from {completed} to {written}: rows {written}-"
                f"{completed - 1} hold no data and are measured again"
            )
        return _Series(group, written, frames)

    def _checked_structured(self, group, header) -> _Series:
        """The structured patterns' series, checked as the reader checks them (their levels
        are what a resumed scan shows), its images of the scan's shape."""
        main_shape = self._main.group["positive"].shape[1:]
        names, _, _, _ = structured_parts(self.path, group, header.pattern_shape, main_shape)
        done = _stored_completed(group)
        return self._checked_series(group, len(names), done, STRUCTURED_FRAMES)

    def _check_rows(self, header) -> None:
        """The stored patterns must be the ones the file's attributes make (the scan's family,
        and Bernoulli rows from ``count`` on for the held-out ones): a resumed scan shows the
        stored rows, and rows that differ mean the file was damaged or is not this plan's."""
        shape = header.pattern_shape
        width = (shape[0] * shape[1] + 7) // 8
        if header.pattern_set is None:
            raise DualpixError(
                f"{self.path}: its patterns are of kind {text(header.attrs['pattern_kind'])!r}, "
                "which dualpix cannot make; not resumable (its completed patterns still "
                "reconstruct)"
            )
        held_out = PatternSet("bernoulli", shape, self.validation_count, header.seed, header.count)
        for series, rows in ((self._main, header.pattern_set), (self._validation, held_out)):
            if series is None:
                continue
            patterns = series.group["patterns"]
            if patterns.dtype != np.uint8 or patterns.ndim != 2 or patterns.shape[1] != width:
                raise DualpixError(
                    f"{self.path}: patterns of shape {patterns.shape} and type {patterns.dtype} "
                    f"are not packed rows of a {shape[1]}x{shape[0]} grid; not resumable"
                )
            bad = regenerated_mismatch(patterns, rows)
            if bad is not None:
                index = rows.start + bad
                raise DualpixError(
                    f"{self.path}: stored pattern {index} is not row {index} of seed "
                    f"{rows.seed} ({rows.family}); the file is damaged or not this scan's, so it "
                    "cannot be resumed (its completed patterns still reconstruct)"
                )

    @property
    def count(self) -> int:
        return self._main.count

    @property
    def validation_count(self) -> int:
        return self._validation.count if self._validation else 0

    def snapshot(self) -> Acquisition:
        """The completed scan patterns as written so far (a preview reconstructs these)."""
        series, m = self._main, self._main.completed
        attrs = dict(self._file.attrs)
        shape = tuple(int(v) for v in attrs["pattern_shape"])
        return Acquisition(
            path=self.path,
            mode=text(attrs["mode"]),
            pattern_shape=shape,
            seed=int(attrs["seed"]),
            count=self.count,
            completed=m,
            patterns=series.group["patterns"][:m],
            positive=series.group["positive"][:m],
            negative=series.group["negative"][:m],
            attrs=attrs,
        )

    def packed_patterns(self, validation: bool = False):
        """The stored packed patterns, read as they are sliced: what a resumed scan shows (the
        file is the truth)."""
        series = self._validation if validation else self._main
        return series.group["patterns"] if series else np.zeros((0, 0), np.uint8)

    @property
    def completed(self) -> int:
        return self._main.completed

    @property
    def structured_count(self) -> int:
        return self._structured.count if self._structured else 0

    @property
    def structured_completed(self) -> int:
        return self._structured.completed if self._structured else 0

    def structured_levels(self, index: int) -> np.ndarray:
        """Structured pattern ``index``'s grey levels as stored (what a resumed scan shows)."""
        return self._structured.group["patterns"][index]

    @property
    def validation_completed(self) -> int:
        return self._validation.completed if self._validation else 0

    def append(self, positive: np.ndarray | float, negative: np.ndarray | float) -> None:
        """Record the next pattern's two halves; written out in batches."""
        self._main.append(positive, negative)
        self._flush_if_due(self._main)

    def append_validation(self, positive: np.ndarray | float, negative: np.ndarray | float):
        """Record the next held-out pattern's two halves."""
        if self._validation is None:
            raise DualpixError(f"{self.path}: this scan has no validation patterns")
        self._validation.append(positive, negative)
        self._flush_if_due(self._validation)

    def append_structured(self, image: np.ndarray) -> None:
        """Record the next structured pattern's camera image."""
        if self._structured is None:
            raise DualpixError(f"{self.path}: this scan has no structured validation patterns")
        self._structured.append(image)
        self._flush_if_due(self._structured)

    def _flush_if_due(self, series: _Series) -> None:
        due = time.monotonic() - self._last_flush >= FLUSH_SECONDS
        if len(series.pending) >= FLUSH_PATTERNS or due:
            self.flush()

    def flush(self) -> None:
        """Write pending measurements, fsync them, then raise ``completed`` and flush that."""
        if self._failed is not None:
            return
        try:
            for series in (self._main, self._validation, self._structured):
                if series is not None:
                    series.write(self._sync)
            self._file.flush()
        except OSError as error:
            self._fail(error)
        self._last_flush = time.monotonic()

    def write_dataset(self, name: str, data: np.ndarray) -> None:
        """An extra dataset such as ``dark``, ``flood`` or ``ground_truth/image``."""
        try:
            self._file.create_dataset(name, data=data)
            self._file.flush()
        except OSError as error:
            self._fail(error)

    def read_dataset(self, name: str) -> np.ndarray | None:
        """An extra dataset as stored, or None."""
        return self._file[name][()] if name in self._file else None

    def close(self) -> None:
        if not self._file.id.valid:
            return
        if self._failed is not None:
            self._abandon()
            return
        self.flush()
        try:
            self._sync()
            self._file.close()
        except OSError as error:
            self._fail(error)

    def __enter__(self) -> "AcquisitionWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _sync(self) -> None:
        """Everything written so far onto the disk itself, not only into the OS's cache; and
        the file still where it was (a deleted folder or an unplugged disk loses writes to an
        open file without any error)."""
        self._file.flush()
        handle = self._file.id.get_vfd_handle()
        os.fsync(handle)
        opened = os.fstat(handle)
        try:
            here = os.stat(self.path)
        except OSError:
            here = None
        if here is None or (here.st_dev, here.st_ino) != (opened.st_dev, opened.st_ino):
            safe = self._main.completed if hasattr(self, "_main") else 0
            self._failed = "vanished"
            self._abandon()
            raise DualpixError(
                f"{self.path} vanished while the scan wrote it (deleted, moved, or its disk "
                f"unplugged) after {safe} patterns; if it was moved, go on with --resume where "
                "it is now, otherwise scan again"
            )

    def _fail(self, error: OSError):
        """Stop writing for good (nothing more is counted) and say what is safe."""
        self._failed = _reason(error)
        safe = self._main.completed
        held = f" and {self._validation.completed} held-out" if self._validation else ""
        if getattr(self, "_structured", None) is not None:
            held += f" and {self._structured.completed} structured"
        self._abandon()
        raise DualpixError(
            f"{self.path}: writing failed ({self._failed}) after {safe}{held} patterns, which "
            f"are safe in the file; free space (or reconnect the disk) and go on with "
            f"dualpix scan {self.mode} --out {self.path} --resume"
        )

    def _abandon(self) -> None:
        """Close the file without writing more; its counted rows are already on disk."""
        try:
            if self._file.id.valid:
                self._file.close()
        except (OSError, RuntimeError, ValueError):
            pass


def _allocate(group, names: tuple[str, ...], count: int, measurement_shape) -> None:
    """Measurement datasets of ``count`` rows, full size, allocated now and NaN until measured;
    chunked by the rule docs/formats.md gives."""
    import h5py

    per_pattern = 4 * int(np.prod(measurement_shape, dtype=np.int64))
    chunk_rows = max(1, min(count, FLUSH_PATTERNS, CHUNK_BYTES // max(per_pattern, 1)))
    early = h5py.h5p.create(h5py.h5p.DATASET_CREATE)
    early.set_alloc_time(h5py.h5d.ALLOC_TIME_EARLY)
    for name in names:
        group.create_dataset(
            name,
            shape=(count, *measurement_shape),
            dtype=np.float32,
            chunks=(chunk_rows, *measurement_shape),
            fillvalue=np.nan,
            fill_time="alloc",
            dcpl=early,
        )


def _fixed(value: str) -> np.bytes_:
    """A string attribute as fixed-length UTF-8 bytes: stored in the attribute itself, not in
    HDF5's global heap, whose damaged entries can send the library into a loop on reading."""
    return np.bytes_(value.encode("utf-8"))


def _written_rows(group, completed: int, frames=HALVES, block: int = 4096) -> int:
    """How many of the first ``completed`` rows hold data (no row of NaN in any of ``frames``)."""
    for first in range(0, completed, block):
        stop = min(completed, first + block)
        for name in frames:
            values = group[name][first:stop].reshape(stop - first, -1)
            empty = np.flatnonzero(np.isnan(values).all(axis=1)) if values.size else []
            if len(empty):
                return first + int(empty[0])
    return completed


def _stored_completed(group) -> int:
    """A group's ``completed`` attribute, or -1 (refused by the range check) if it is not an
    integer."""
    done = group.attrs.get("completed")
    return int(done) if isinstance(done, (int, np.integer)) else -1


def _count(rows) -> int:
    return rows.count if isinstance(rows, PatternSet) else len(rows)


def _reason(error: OSError) -> str:
    """The OS's words for a failed write, from h5py's long messages too."""
    if error.errno:
        return os.strerror(error.errno)
    message = str(error)
    for code in (errno.ENOSPC, errno.EIO, errno.ENOENT, errno.EDQUOT, errno.EROFS, errno.EACCES):
        if f"errno = {code}" in message or os.strerror(code) in message:
            return os.strerror(code)
    return message.split("\n")[0][:200]
