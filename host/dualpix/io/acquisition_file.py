"""Reading the HDF5 acquisition file (format "dualpix-acquisition", version 1), checked.

The reader needs only the required attributes and datasets, accepts any integer type, and
reads patterns from the file itself (the file is the truth: rows from other tools need not
follow the seed). The pattern family's attributes are checked into a ``PatternSet``; the fast
operators of the Hadamard families are offered only when the stored rows are the ones those
attributes make. Everything is checked before anything large is read. The writer is
:mod:`dualpix.io.acquisition_writer`.
"""

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dualpix.errors import DualpixError
from dualpix.io.limits import byte_size, memory_budget
from dualpix.patterns import FAMILIES, PatternSet, grid_problem, pack_signs, unpack_signs
from dualpix.patterns.families import BLOCK_ROWS

FORMAT = "dualpix-acquisition"
VERSION = 1
MODES = ("single-pixel", "transport")
HALVES = ("positive", "negative")
"""what each random pattern measures"""
STRUCTURED_FRAMES = ("images",)
"""what each structured validation pattern measures: one image under its grey levels"""
_DAMAGE = (OSError, KeyError, RuntimeError, TypeError, ValueError)
"""what h5py raises on a damaged file: each becomes one line"""


@dataclass
class Measurements:
    """Packed patterns and both halves, row for row (the validation set of a scan)."""

    patterns: np.ndarray
    positive: np.ndarray
    negative: np.ndarray

    def signs(self, pixels: int, dtype: type = np.float32) -> np.ndarray:
        return unpack_signs(self.patterns, pixels, dtype)


@dataclass
class StructuredFrames:
    """Structured validation patterns (any images, shown as grey levels) and the camera image
    under each: the completed ones, row for row."""

    names: list[str]
    patterns: np.ndarray
    """(S, h, w) float32 light levels in [0, 1], as shown"""
    images: np.ndarray
    """(S, *M) float32"""


@dataclass
class Acquisition:
    """What a reconstruction needs from a file: the completed patterns and both halves."""

    path: Path
    mode: str
    pattern_shape: tuple[int, int]
    seed: int
    count: int
    completed: int
    patterns: np.ndarray
    positive: np.ndarray
    negative: np.ndarray
    dark: np.ndarray | None = None
    flood: np.ndarray | None = None
    validation: Measurements | None = None
    structured: StructuredFrames | None = None
    attrs: dict = field(default_factory=dict)
    pattern_set: PatternSet | None = None
    """the completed rows as the file's attributes describe them; None for a kind from another
    tool (the stored rows are all there is)"""
    pattern_note: str | None = None
    """why a Hadamard family's fast operator is not used (its stored rows differ), or None"""

    @property
    def fast_patterns(self) -> PatternSet | None:
        """The pattern set when it is a Hadamard family whose stored rows it regenerates (checked
        at read time), so solvers may apply S through the transform; None: use the stored rows."""
        patterns = self.pattern_set
        if patterns is None or not patterns.is_hadamard or self.pattern_note is not None:
            return None
        return patterns

    @property
    def pixels(self) -> int:
        return self.pattern_shape[0] * self.pattern_shape[1]

    def signs(self, dtype: type = np.float32) -> np.ndarray:
        """The completed patterns as a (completed, h*w) ±1 matrix."""
        return unpack_signs(self.patterns, self.pixels, dtype)

    def differential(self) -> np.ndarray:
        """y = y₊ − y₋ per completed pattern, in float64."""
        return self.positive.astype(np.float64) - self.negative.astype(np.float64)


@dataclass(frozen=True)
class Header:
    """The required root attributes of an acquisition file, checked, and all the others."""

    mode: str
    pattern_shape: tuple[int, int]
    seed: int
    count: int
    completed: int
    validation: int
    """held-out patterns planned (rows of ``validation/patterns``; 0 without the group)"""
    attrs: dict
    pattern_set: PatternSet | None = None
    """all ``count`` rows as the attributes describe them; None for a kind from another tool"""


def read_header(path: str | Path) -> Header:
    """The checked root attributes alone: enough to plan a resumed scan, even of a file whose
    first patterns were never completed."""
    path = Path(path)
    with _open(path) as handle:
        try:
            return _header(path, handle)
        except _DAMAGE as error:
            raise _damaged(path, error) from None


def _open(path: Path):
    """The file, read-only. A scan that is writing it holds HDF5's lock: then it is read
    without the lock, which is safe for what ``completed`` counts (fsynced before counted)."""
    import h5py

    if not path.is_file():
        raise DualpixError(f"{path}: no such file; check the path")
    try:
        return h5py.File(path, "r")
    except OSError as error:
        if "unable to lock file" not in str(error):
            raise DualpixError(
                f"{path}: not an HDF5 file (or damaged); give a dualpix scan file"
            ) from None
    try:
        return h5py.File(path, "r", locking=False)
    except OSError:
        raise DualpixError(
            f"{path} is held by a running scan and cannot be read now; read it when the scan ends"
        ) from None


def _damaged(path: Path, error: BaseException) -> DualpixError:
    reason = str(error).split("\n")[0][:160] or type(error).__name__
    return DualpixError(
        f"{path}: damaged, or not a dualpix scan file ({reason}); if a scan is writing it, "
        "read it when the scan ends"
    )


def _header(path: Path, handle) -> Header:
    attrs = dict(handle.attrs)
    fmt = text(attrs.get("format"))
    if fmt != FORMAT:
        raise DualpixError(f"{path}: format attribute is {fmt!r}, expected {FORMAT!r}")
    version = _integer(path, attrs, "version")
    if version != VERSION:
        raise DualpixError(f"{path}: format version {version} is not supported (only 1)")
    mode = text(attrs.get("mode"))
    if mode not in MODES:
        raise DualpixError(f"{path}: mode is {mode!r}; expected one of {', '.join(MODES)}")
    kind = text(attrs.get("pattern_kind"))
    if not kind:
        raise DualpixError(
            f"{path}: pattern_kind is {kind!r}; give the pattern family's name (such as "
            "'bernoulli') or the name of the tool that made the rows"
        )
    seed = _integer(path, attrs, "seed")
    count = _integer(path, attrs, "count")
    completed = _integer(path, attrs, "completed")
    shape = np.asarray(attrs.get("pattern_shape", []))
    if shape.shape != (2,) or not np.issubdtype(shape.dtype, np.integer) or shape.min() < 1:
        raise DualpixError(f"{path}: pattern_shape must be two positive integers [h, w]")
    problem = grid_problem((int(shape[0]), int(shape[1])))
    if problem is not None:
        raise DualpixError(f"{path}: {problem}; not a scan dualpix can read")
    pattern_shape = (int(shape[0]), int(shape[1]))
    group = handle.get("validation")
    held_out = group.get("patterns") if hasattr(group, "get") else None
    validation = len(held_out) if hasattr(held_out, "shape") and held_out.ndim == 2 else 0
    patterns = _pattern_set(path, {**attrs, "seed": seed}, kind, pattern_shape, count)
    return Header(mode, pattern_shape, seed, count, completed, validation, attrs, patterns)


def _pattern_set(path: Path, attrs: dict, kind: str, shape, count: int) -> PatternSet | None:
    """The set a known family's attributes describe (checked, one line if they describe
    none; ``attrs["seed"]`` already an int); None for a kind from another tool, whose stored
    rows stay valid."""
    if kind not in FAMILIES or (kind == "bernoulli" and not 0 <= attrs["seed"] < 2**63):
        return None  # Bernoulli rows are read as stored: a seed no scan makes is no damage
    if count < 0:
        raise DualpixError(f"{path}: count is {count}; it must not be negative")
    try:
        return PatternSet.from_attributes(attrs, shape, count)
    except DualpixError as error:
        raise DualpixError(f"{path}: {error}; the file's pattern attributes are damaged") from None


def regenerated_mismatch(stored, patterns: PatternSet) -> int | None:
    """The first row of ``stored`` (packed, len ``patterns.count``, a dataset or an array) that
    is not what ``patterns`` makes, or None: checked block by block, never the whole set."""
    for first in range(0, patterns.count, BLOCK_ROWS):
        size = min(BLOCK_ROWS, patterns.count - first)
        made = pack_signs(patterns.signs(first, size))
        block = np.asarray(stored[first : first + size])
        if not np.array_equal(block, made):
            return first + int(np.flatnonzero((block != made).any(axis=1))[0])
    return None


def read_acquisition(path: str | Path) -> Acquisition:
    """Open and validate an acquisition file; every problem is one DualpixError line."""

    path = Path(path)
    with _open(path) as handle:
        try:
            return _read(path, handle)
        except _DAMAGE as error:
            raise _damaged(path, error) from None


def _read(path: Path, handle) -> Acquisition:
    header = _header(path, handle)
    mode, pattern_shape, completed = header.mode, header.pattern_shape, header.completed
    if completed < 1:
        raise DualpixError(f"{path}: no pattern completed yet; finish or resume the scan")
    if completed > header.count:
        raise DualpixError(f"{path}: completed ({completed}) exceeds count ({header.count})")
    series = [(handle, completed)]
    group = _member(path, handle, "validation", optional=True)
    done = 0
    if group is not None:
        done = _integer(path, dict(group.attrs), "completed", "validation/")
        if done > 0:
            series.append((group, done))
    _check_memory(path, [(*_series_datasets(path, g), m) for g, m in series], pattern_shape)
    patterns, positive, negative = _read_series(path, handle, completed, pattern_shape)
    measurement = positive.shape[1:]
    dims = len(measurement)
    colours = measurement[-1] if dims in (1, 3) else 1
    if (
        (mode == "single-pixel" and dims not in (0, 1))
        or (mode == "transport" and dims not in (2, 3))
        or colours not in (1, 3)
    ):
        raise DualpixError(
            f"{path}: positive has shape {positive.shape}, which is not a {mode} scan "
            "((k,) or (k, 3) for single-pixel; (k, H, W) or (k, H, W, 3) for transport)"
        )
    validation = None
    if done > 0:
        validation = Measurements(*_read_series(path, group, done, pattern_shape))
        if validation.positive.shape[1:] != measurement:
            raise DualpixError(
                f"{path}: validation images {validation.positive.shape[1:]} differ from "
                f"the scan's {measurement}"
            )
    structured = None
    if group is not None and _member(path, group, "structured", optional=True) is not None:
        structured = _read_structured(path, group["structured"], pattern_shape, measurement)
    extras = {name: _extra(path, handle, name, measurement) for name in ("dark", "flood")}
    pattern_set, note = _completed_set(header, patterns)
    return Acquisition(
        path=path,
        mode=mode,
        pattern_shape=pattern_shape,
        seed=header.seed,
        count=header.count,
        completed=completed,
        patterns=patterns,
        positive=positive,
        negative=negative,
        dark=extras["dark"],
        flood=extras["flood"],
        validation=validation,
        structured=structured,
        attrs={key: text(v) if isinstance(v, bytes) else v for key, v in header.attrs.items()},
        pattern_set=pattern_set,
        pattern_note=note,
    )


def _completed_set(header: Header, packed: np.ndarray) -> tuple[PatternSet | None, str | None]:
    """The completed rows' pattern set and, for a Hadamard family whose stored rows are not
    the ones it makes, why its fast operator is not used (Bernoulli rows are used as stored,
    so they are not regenerated)."""
    if header.pattern_set is None:
        return None, None
    patterns = header.pattern_set.with_rows(0, header.completed)
    if not patterns.is_hadamard:
        return patterns, None
    bad = regenerated_mismatch(packed, patterns)
    if bad is None:
        return patterns, None
    return patterns, (
        f"stored pattern {bad} is not row {bad} of the file's {patterns.family} set (seed "
        f"{patterns.seed}); reconstructing with the stored rows as a dense matrix (slower)"
    )


def _member(path: Path, group, name: str, optional: bool = False, dataset: bool = False):
    """``group[name]``: stored in this file (no soft or external link), of the right kind."""
    import h5py

    where = f"{group.name.strip('/')}/" if group.name != "/" else ""
    link = group.get(name, getlink=True)
    if link is None:
        if optional:
            return None
        raise DualpixError(f"{path}: dataset {where + name!r} is missing; not a complete scan file")
    if isinstance(link, (h5py.SoftLink, h5py.ExternalLink)):
        raise DualpixError(
            f"{path}: {where}{name} is a link to elsewhere; a scan file holds its own data"
        )
    member = group[name]
    kind = h5py.Dataset if dataset else h5py.Group
    if not isinstance(member, kind):
        raise DualpixError(f"{path}: {where}{name} is not a {kind.__name__.lower()}")
    return member


def _series_datasets(path: Path, group) -> tuple:
    return tuple(
        _member(path, group, name, dataset=True) for name in ("patterns", "positive", "negative")
    )


def _check_memory(path: Path, series: list[tuple], pattern_shape: tuple[int, int]) -> None:
    """Refuse before reading a file that would not fit in memory once read and its patterns
    unpacked (as reconstruction does): a small file can claim a huge grid or size."""
    pixels = pattern_shape[0] * pattern_shape[1]
    needed = 0
    for patterns, positive, _, rows in series:
        values = int(np.prod(positive.shape[1:], dtype=np.int64))
        needed += rows * (patterns.shape[-1] if patterns.ndim else 0)
        needed += rows * (8 * values + 4 * pixels)
    budget = memory_budget()
    if needed > budget:
        raise DualpixError(
            f"{path}: reading and reconstructing it needs about {byte_size(needed)} of memory, "
            f"more than the {byte_size(budget)} this machine allows; use a machine with more "
            "memory"
        )


def _read_series(path: Path, group, completed: int, pattern_shape: tuple[int, int]):
    """The first ``completed`` patterns and halves of a group, checked for type, shape, range
    and NaN before they are used."""
    where = group.name.strip("/")
    prefix = f"{where}/" if where else ""
    patterns, *halves = _series_datasets(path, group)
    n = pattern_shape[0] * pattern_shape[1]
    if patterns.dtype.kind not in "ui":
        raise DualpixError(
            f"{path}: {prefix}patterns are of type {patterns.dtype}; expected packed bytes (uint8)"
        )
    if patterns.ndim != 2 or patterns.shape[1] != (n + 7) // 8 or patterns.shape[0] < completed:
        raise DualpixError(
            f"{path}: {prefix}patterns has shape {patterns.shape}, expected "
            f"({completed} or more, {(n + 7) // 8}) for pattern_shape {list(pattern_shape)}"
        )
    for dataset in halves:
        if dataset.dtype.kind not in "fiu":
            raise DualpixError(
                f"{path}: {dataset.name.lstrip('/')} is of type {dataset.dtype}; expected numbers"
            )
        if (
            dataset.ndim < 1
            or dataset.shape[0] < completed
            or dataset.shape[1:] != halves[0].shape[1:]
        ):
            raise DualpixError(
                f"{path}: {dataset.name.lstrip('/')} has shape {dataset.shape}; both halves "
                f"need {completed} or more rows of the same shape"
            )
    packed = patterns[:completed]
    if packed.dtype != np.uint8:
        if packed.size and (packed.min() < 0 or packed.max() > 255):
            raise DualpixError(
                f"{path}: {prefix}patterns hold values outside 0..255; they are not packed bits"
            )
        packed = packed.astype(np.uint8)
    positive, negative = (d[:completed].astype(np.float32, copy=False) for d in halves)
    for name, values in (("positive", positive), ("negative", negative)):
        bad = np.flatnonzero(~np.isfinite(values.reshape(completed, -1)).all(axis=1))
        if bad.size:
            raise DualpixError(
                f"{path}: {prefix}{name}[{bad[0]}] is NaN or infinite ({bad.size} patterns); "
                "remeasure them or lower 'completed'"
            )
    return packed, positive, negative


def structured_parts(path: Path, group, pattern_shape: tuple[int, int], measurement: tuple):
    """A ``validation/structured`` group's names, grey levels (read, finite, in [0, 1]), images
    dataset and ``completed``, each checked before use; the images themselves are not read."""
    where = "validation/structured/"
    done = _integer(path, dict(group.attrs), "completed", where)
    levels, names, images = (
        _member(path, group, name, dataset=True) for name in ("patterns", "names", "images")
    )
    count = levels.shape[0] if levels.ndim else 0
    if levels.dtype.kind != "f" or levels.shape != (count, *pattern_shape) or count < 1:
        raise DualpixError(
            f"{path}: {where}patterns has shape {levels.shape} and type {levels.dtype}; expected "
            f"float grey levels (S, {pattern_shape[0]}, {pattern_shape[1]}), S >= 1"
        )
    if names.dtype.kind not in "SO" or names.shape != (count,):
        raise DualpixError(
            f"{path}: {where}names has shape {names.shape} and type {names.dtype}; expected "
            f"{count} strings, one per pattern"
        )
    if images.dtype.kind not in "fiu" or images.shape != (count, *measurement):
        raise DualpixError(
            f"{path}: {where}images has shape {images.shape} and type {images.dtype}; expected "
            f"numbers ({count}, {', '.join(str(n) for n in measurement)}), one scan image each"
        )
    if not 0 <= done <= count:
        raise DualpixError(f"{path}: {where}completed is {done}, outside 0..{count}")
    values = int(np.prod(measurement, dtype=np.int64))
    needed = count * 4 * (pattern_shape[0] * pattern_shape[1] + values)
    if needed > memory_budget():
        raise DualpixError(
            f"{path}: {where} needs about {byte_size(needed)} of memory, more than the "
            f"{byte_size(memory_budget())} this machine allows; use a machine with more memory"
        )
    grey = levels[()].astype(np.float32)
    if not (np.isfinite(grey).all() and grey.min() >= 0 and grey.max() <= 1):
        raise DualpixError(
            f"{path}: {where}patterns holds values outside 0..1 (or NaN); the file is damaged"
        )
    words = [text(name) for name in names[()]]
    if any(word is None for word in words):
        raise DualpixError(f"{path}: {where}names holds something other than text")
    return words, grey, images, done


def _read_structured(path: Path, group, pattern_shape, measurement) -> StructuredFrames | None:
    """The completed structured patterns and their images, checked (None: none completed)."""
    names, levels, images, done = structured_parts(path, group, pattern_shape, measurement)
    if done == 0:
        return None
    measured = images[:done].astype(np.float32)
    bad = np.flatnonzero(~np.isfinite(measured.reshape(done, -1)).all(axis=1))
    if bad.size:
        raise DualpixError(
            f"{path}: validation/structured/images[{bad[0]}] is NaN or infinite ({bad.size} "
            "images); remeasure them or lower its 'completed'"
        )
    return StructuredFrames(names[:done], levels[:done], measured)


def _extra(path: Path, handle, name: str, measurement: tuple) -> np.ndarray | None:
    """An optional ``dark`` or ``flood`` reading: one measurement's shape, finite numbers."""
    dataset = _member(path, handle, name, optional=True, dataset=True)
    if dataset is None:
        return None
    if dataset.dtype.kind not in "fiu" or dataset.shape != measurement:
        raise DualpixError(
            f"{path}: {name} has shape {dataset.shape} and type {dataset.dtype}; expected one "
            f"measurement of shape {measurement} (or no {name} at all)"
        )
    values = dataset[()].astype(np.float32)
    if not np.isfinite(values).all():
        raise DualpixError(f"{path}: {name} holds NaN or infinite values; remeasure it")
    return values


def text(value) -> str | None:
    if isinstance(value, bytes):
        return value.decode("utf-8", "replace")
    return value if isinstance(value, str) else None


def _integer(path: Path, attrs: dict, name: str, where: str = "") -> int:
    value = attrs.get(name)
    if isinstance(value, np.ndarray) and value.shape in ((), (1,)):
        value = value.reshape(()).item() if np.issubdtype(value.dtype, np.integer) else None
    if isinstance(value, (int, np.integer)) and not isinstance(value, bool):
        return int(value)
    raise DualpixError(f"{path}: attribute {where + name!r} is missing or not an integer")
