"""The light transport T and what it is for: relighting (T l) and dual images (Tᵀ c).

T is stored row-sparse: each camera pixel's reflectance function, in the spatial basis (T
itself) or in a wavelet basis Ψ (rows of X with T = X Ψ, the paper's Eq. 9), so that relighting
is T l = X (Ψ l) and the dual image is Tᵀ c = Ψᵀ (Xᵀ c): never a dense r x n matrix. A mixed
transport has each row in a basis of its own pixel's choosing: T = Σ_b C_b Ψ_b, C_b holding the
rows of the pixels in basis b, so T l = Σ_b C_b (Ψ_b l) and Tᵀ c = Σ_b Ψ_bᵀ (C_bᵀ c).

A transport with a global part (``reconstruction.transport.global_light``) adds G W: the
weights G (r x m) of m smooth tents W (m x n), both small and dense, so T l gains G (W l) and
Tᵀ c gains Wᵀ (Gᵀ c).
"""

import math
import zipfile
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np
import scipy.sparse

from dualpix.errors import DualpixError
from dualpix.io.atomic import atomic_output
from dualpix.io.images import npy_header, short_reason
from dualpix.io.limits import byte_size, memory_budget
from dualpix.reconstruction.operators import Basis, make_basis

MIXED = "mixed"


@dataclass
class LightTransport:
    """Camera pixels x projector cells, both row-major, as a CSR matrix: each row the
    coefficients of a pixel's reflectance function in ``basis`` (mixed: in its own basis)."""

    matrix: scipy.sparse.csr_matrix
    camera_shape: tuple[int, int]
    projector_shape: tuple[int, int]
    basis: str = "identity"
    """every row's basis, or "mixed": row i in basis ``bases[row_basis[i]]``"""
    level: int | None = None
    """wavelet levels of ``basis`` (stored, so a later change of default cannot misread it)"""
    bases: tuple[tuple[str, int | None], ...] = ()
    """mixed only: the bases rows are in, each with its wavelet levels (None for identity)"""
    row_basis: np.ndarray | None = None
    """mixed only: per camera pixel, the index into ``bases`` of its row's basis"""
    global_functions: np.ndarray | None = None
    """W (m, n): the global part's smooth functions over the pattern grid, or None"""
    global_weights: np.ndarray | None = None
    """G (r, m): each camera pixel's weights of ``global_functions``; T = C Ψ + G W"""

    def __post_init__(self) -> None:
        rows = self.camera_shape[0] * self.camera_shape[1]
        cells = self.projector_shape[0] * self.projector_shape[1]
        if self.matrix.shape != (rows, cells):
            raise DualpixError(
                f"transport matrix {self.matrix.shape} does not match camera "
                f"{list(self.camera_shape)} x projector {list(self.projector_shape)}"
            )
        mixed = self.basis == MIXED
        if mixed != bool(self.bases) or mixed != (self.row_basis is not None):
            raise DualpixError("a mixed transport, and only a mixed one, has bases and row_basis")
        if mixed and not _indices(self.row_basis, rows, len(self.bases)):
            raise DualpixError(
                f"row_basis must give each of the {rows} camera pixels one of the "
                f"{len(self.bases)} bases (an index from 0)"
            )
        problem = _global_problem(self.global_functions, self.global_weights, rows, cells)
        if problem:
            raise DualpixError(problem)

    @cached_property
    def _parts(self) -> list[tuple[slice | np.ndarray, scipy.sparse.csr_matrix, Basis]]:
        """(camera rows, their coefficients C_b, Ψ_b) per basis, so that T = Σ_b C_b Ψ_b.

        Built once: a wavelet's level matrices come from PyWavelets and cost more than a product.
        """
        if self.basis != MIXED:
            basis = make_basis(self.basis, self.projector_shape, self.level)
            return [(slice(None), self.matrix, basis)]
        parts = []
        for index, (name, level) in enumerate(self.bases):
            rows = np.flatnonzero(self.row_basis == index)
            parts.append((rows, self.matrix[rows], make_basis(name, self.projector_shape, level)))
        return parts

    @property
    def basis_names(self) -> tuple[str, ...]:
        return tuple(name for name, _ in self.bases) if self.basis == MIXED else (self.basis,)

    def pixels_per_basis(self) -> dict[str, int]:
        """Camera pixels with a reflectance function (a nonempty row), per basis."""
        nonempty = np.diff(self.matrix.indptr) > 0
        names = self.basis_names
        which = self.row_basis if self.row_basis is not None else np.zeros(len(nonempty), int)
        counts = np.bincount(which[nonempty], minlength=len(names))
        return dict(zip(names, (int(count) for count in counts), strict=True))

    def global_pixels(self) -> int:
        """Camera pixels with a global part (a nonzero tent weight)."""
        if self.global_weights is None:
            return 0
        return int(np.count_nonzero(np.any(self.global_weights != 0, axis=1)))

    def relight(self, pattern: np.ndarray) -> np.ndarray:
        """The camera image under projector light ``pattern`` (h, w) or (h*w,): T l."""
        cells = self._cells(pattern)
        image = np.zeros(self.matrix.shape[0])
        for rows, coefficients, basis in self._parts:
            image[rows] = coefficients @ basis.forward(cells)
        if self.global_functions is not None:
            with np.errstate(over="ignore", invalid="ignore"):  # overflow is refused below
                image += self.global_weights @ (self.global_functions @ cells)
        return _finite(image, "relit image").reshape(self.camera_shape)

    def dual(self, camera_light: np.ndarray | None = None) -> np.ndarray:
        """The scene seen from the projector, lit from the camera by ``camera_light``: Tᵀ c.

        With no light given, the camera is flood-lit (every pixel 1): the dual photograph.
        """
        if camera_light is None:
            light = np.ones(self.matrix.shape[0])
        else:
            light = _flat(camera_light, self.camera_shape, "camera light", "the camera")
        cells = np.zeros(self.matrix.shape[1])
        for rows, coefficients, basis in self._parts:
            cells += basis.adjoint(coefficients.T @ light[rows])
        if self.global_functions is not None:
            with np.errstate(over="ignore", invalid="ignore"):  # overflow is refused below
                cells += self.global_functions.T @ (self.global_weights.T @ light)
        return _finite(cells, "dual image").reshape(self.projector_shape)

    def _cells(self, pattern: np.ndarray) -> np.ndarray:
        return _flat(pattern, self.projector_shape, "pattern", "the projector grid")

    def save(self, path: str | Path) -> None:
        """A ``.npz`` that ``scipy.sparse.load_npz`` reads as the CSR matrix, plus the shapes
        and the basis (a mixed one: which basis each row is in), written whole or not at all."""
        with atomic_output(path) as temporary:
            self._write(temporary)

    def _write(self, path: Path) -> None:
        matrix = self.matrix.tocsr().astype(np.float32)
        if self.basis == MIXED:
            extras = {
                "bases": np.array(self.basis_names),
                "levels": np.array([level or 0 for _, level in self.bases], dtype=np.int64),
                "row_basis": np.asarray(self.row_basis, dtype=np.uint8),
            }
        else:
            extras = {"level": np.int64(self.level if self.level is not None else 0)}
        if self.global_functions is not None:
            extras["global_functions"] = np.asarray(self.global_functions, dtype=np.float32)
            extras["global_weights"] = np.asarray(self.global_weights, dtype=np.float32)
        # an open file, so that numpy writes under this name (it appends .npz to a name without)
        with open(path, "wb") as handle:
            np.savez_compressed(
                handle,
                format=np.bytes_(b"csr"),
                shape=np.asarray(matrix.shape),
                data=matrix.data,
                indices=matrix.indices,
                indptr=matrix.indptr,
                camera_shape=np.asarray(self.camera_shape),
                projector_shape=np.asarray(self.projector_shape),
                basis=np.str_(self.basis),
                **extras,
            )


# The memory a transport file may ask for once read (its arrays, the images relighting and dual
# images need, wavelet level matrices) is io.limits' budget: a file that asks for more is
# refused before anything is allocated.

_FIX = (
    "the file is damaged or not written by dualpix reconstruct; reconstruct it again from its scan"
)

# each array the reader knows: the dtype kinds it may have, its number of dimensions
_ARRAYS = {
    "format": ("SU", 0),
    "shape": ("iu", 1),
    "data": ("f", 1),
    "indices": ("iu", 1),
    "indptr": ("iu", 1),
    "camera_shape": ("iu", 1),
    "projector_shape": ("iu", 1),
    "basis": ("SU", 0),
    "level": ("iu", 0),
    "bases": ("SU", 1),
    "levels": ("iu", 1),
    "row_basis": ("iu", 1),
    "global_functions": ("f", 2),
    "global_weights": ("f", 2),
}
_REQUIRED = ("format", "shape", "data", "indices", "indptr", "camera_shape", "projector_shape")
_KIND_NAMES = {"SU": "text", "iu": "integers", "f": "floating-point numbers"}
MAX_SIDE = 2**20
"""the longest camera or projector side a transport file may give"""
MAX_LEVEL = 30
MAX_BASES = 256
"""``row_basis`` is stored as uint8"""
MAX_GLOBAL_FUNCTIONS = 4096
"""the most functions a global part may have (dualpix writes at most 196 by default)"""


class _Refused(Exception):
    """A problem found in a transport file; ``load_transport`` makes it a one-line error."""


class _TooLarge(Exception):
    """A transport file that asks for more memory than ``memory_budget()``."""


def load_transport(path: str | Path) -> LightTransport:
    """Read a transport file written by :meth:`LightTransport.save`, checking all of it first.

    Every array's presence, dtype and shape, the shapes against each other, the CSR structure
    (row pointers, column indices in range, finite values) and the memory it would take are
    checked before a matrix is built, so a damaged or hostile file is one ``DualpixError``.
    """
    path = Path(path)
    if not path.is_file():
        raise DualpixError(f"{path}: no such file; check the path")
    try:
        if path.stat().st_size == 0:
            raise _Refused("the file is empty (0 bytes)")
        return _read_transport(path)
    except _Refused as problem:
        raise DualpixError(
            f"{path}: not a dualpix light transport file: {problem}; {_FIX}"
        ) from None
    except _TooLarge as problem:
        raise DualpixError(f"{path}: {problem}") from None
    except OSError as error:
        raise DualpixError(f"{path}: cannot read it ({error.strerror or error})") from None


def _read_transport(path: Path) -> LightTransport:
    with _archive(path) as archive:
        headers = _headers(archive)
        _budget(headers)
        small = {
            key: _text_or_int(key, archive.read_array(key))
            for key in ("format", "shape", "camera_shape", "projector_shape", "basis", "level")
            if key in headers
        }
        if small.get("basis") == MIXED:
            small.update(
                (key, _text_or_int(key, archive.read_array(key)))
                for key in ("bases", "levels")
                if key in headers
            )
        if small["format"] != "csr":
            raise _Refused(f"its matrix format is {small['format']!r}; only 'csr' is read")
        camera = _shape(small, "camera_shape")
        projector = _shape(small, "projector_shape")
        rows, cells = camera[0] * camera[1], projector[0] * projector[1]
        if small["shape"] != [rows, cells]:
            raise _Refused(
                f"its matrix shape {small['shape']} does not match camera {list(camera)} x "
                f"projector {list(projector)} (expected [{rows}, {cells}])"
            )
        basis, level, bases = _bases(small, headers)
        nonzeros = headers["data"][0][0]
        _check_lengths(headers, rows, cells, nonzeros, basis == MIXED, len(bases))
        needed = _memory(headers, rows, cells, projector, basis, bases)
        if needed > memory_budget():
            raise _TooLarge(
                f"this transport would take {byte_size(needed)} of memory ({nonzeros} "
                f"nonzeros, {rows} camera pixels, {cells} projector cells), more than the "
                f"{byte_size(memory_budget())} a transport file may ask for; the file "
                "is damaged, or reconstruct a smaller camera image or pattern grid"
            )
        data = archive.read_array("data")
        indices = archive.read_array("indices")
        indptr = archive.read_array("indptr")
        row_basis = archive.read_array("row_basis") if basis == MIXED else None
        functions, weights = (
            archive.read_array(key) if key in headers else None
            for key in ("global_functions", "global_weights")
        )
    matrix = _csr(data, indices, indptr, rows, cells)
    if row_basis is not None:
        if row_basis.size and int(row_basis.max()) >= len(bases):
            raise _Refused(_row_basis_problem(rows, len(bases)))
        row_basis = row_basis.astype(np.uint8)
    try:
        return LightTransport(
            matrix, camera, projector, basis, level, bases, row_basis, functions, weights
        )
    except DualpixError as error:  # the global part's values are checked here, the rest above
        raise _Refused(str(error)) from None


class _archive:
    """The ``.npz`` as a zip archive whose members are read only after their header is seen."""

    def __init__(self, path: Path):
        try:
            self._zip = zipfile.ZipFile(path)
        except OSError as error:
            if error.errno is not None:
                raise  # the file system's (permission, I/O): not the file's fault
            raise _Refused(
                f"not a .npz (zip) archive, or truncated ({short_reason(error)})"
            ) from None
        except Exception as error:  # zipfile, on an untrusted directory: whatever it raises
            raise _Refused(
                f"not a .npz (zip) archive, or truncated ({short_reason(error)})"
            ) from None
        self.members = {}
        for info in self._zip.infolist():
            key = info.filename.removesuffix(".npy")
            if key in _ARRAYS and info.filename.endswith(".npy"):
                self.members[key] = info

    def __enter__(self):
        return self

    def __exit__(self, *exc_info) -> None:
        self._zip.close()

    def header(self, key: str) -> tuple[tuple[int, ...], np.dtype]:
        info = self.members[key]
        with self._decoding(key):
            with self._zip.open(info) as member:
                shape, dtype, _, offset = npy_header(member)
        if dtype.hasobject:
            raise _Refused(f"array {key!r} holds Python objects (a pickle), which are never loaded")
        stored = offset + math.prod(shape) * dtype.itemsize
        if stored != info.file_size:
            raise _Refused(
                f"array {key!r} is {info.file_size} bytes in the archive but its header "
                f"promises {stored}"
            )
        return shape, dtype

    def read_array(self, key: str) -> np.ndarray:
        with self._decoding(key):
            with self._zip.open(self.members[key]) as member:
                array = np.lib.format.read_array(member, allow_pickle=False)
                if member.read(1):  # reading to the end checks the member's CRC
                    raise _Refused(f"array {key!r} has bytes after its data")
        return array

    @staticmethod
    @contextmanager
    def _decoding(key: str) -> Iterator[None]:
        """Any failure of zip or .npy decoding (bad CRC, bad deflate stream, truncation, a
        mangled header or compression method) as one refusal naming the array."""
        try:
            yield
        except (_Refused, _TooLarge):
            raise
        except Exception as error:  # a parser of untrusted bytes: whatever it raises
            raise _Refused(f"array {key!r} is damaged ({short_reason(error)})") from None


def _count(count: int, total: int, what: str) -> str:
    return f"{count} of the {total} {what} {'is' if count == 1 else 'are'}"


def _headers(archive: _archive) -> dict[str, tuple[tuple[int, ...], np.dtype]]:
    """Every known array's (shape, dtype), checked against ``_ARRAYS``; none read yet."""
    missing = [key for key in _REQUIRED if key not in archive.members]
    if missing:
        raise _Refused(f"it has no {', '.join(repr(key) for key in missing)} array")
    headers = {}
    for key in archive.members:
        shape, dtype = archive.header(key)
        kinds, ndim = _ARRAYS[key]
        if dtype.kind not in kinds or (kinds == "f" and dtype.itemsize > 8):
            raise _Refused(f"array {key!r} is {dtype}, not {_KIND_NAMES[kinds]}")
        if dtype.kind in "iu" and dtype.itemsize > 8:
            raise _Refused(f"array {key!r} is {dtype}, not 64-bit integers or narrower")
        if dtype.kind in "SU" and dtype.itemsize > 4 * 256:
            raise _Refused(f"array {key!r} holds text of {dtype.itemsize} bytes per item")
        if len(shape) != ndim:
            raise _Refused(f"array {key!r} has shape {shape}; expected {ndim} dimension(s)")
        headers[key] = (shape, dtype)
    for key in ("shape", "camera_shape", "projector_shape"):
        if headers[key][0] != (2,):
            raise _Refused(f"array {key!r} has shape {headers[key][0]}; expected two integers")
    return headers


def _budget(headers: dict[str, tuple[tuple[int, ...], np.dtype]]) -> None:
    """Refuse arrays whose headers alone promise more than the budget (a decompression bomb)."""
    stored = sum(math.prod(shape) * dtype.itemsize for shape, dtype in headers.values())
    if stored > memory_budget():
        raise _TooLarge(
            f"its arrays would take {byte_size(stored)} of memory, more than the "
            f"{byte_size(memory_budget())} a transport file may ask for; the file is "
            "damaged, or reconstruct a smaller camera image or pattern grid"
        )


def _text_or_int(key: str, value: np.ndarray):
    """A small array as Python values: text as str, integers as int (0-d) or a list."""
    if value.dtype.kind == "S":
        try:
            value = np.char.decode(value, "ascii")
        except UnicodeDecodeError:
            raise _Refused(f"array {key!r} is not ASCII text") from None
    if value.dtype.kind == "U":
        names = [str(name) for name in np.atleast_1d(value)]
        for name in names:
            if not name or len(name) > 64 or not name.isprintable():
                raise _Refused(f"array {key!r} holds {name[:64]!r}, not a basis name")
        return names[0] if value.ndim == 0 else names
    return int(value) if value.ndim == 0 else [int(v) for v in value]


def _shape(small: dict, key: str) -> tuple[int, int]:
    sides = small[key]
    if not all(1 <= side <= MAX_SIDE for side in sides):
        raise _Refused(f"{key} is {sides}; expected two sides from 1 to {MAX_SIDE}")
    return sides[0], sides[1]


def _bases(small: dict, headers: dict) -> tuple[str, int | None, tuple]:
    """The basis, its levels, and a mixed transport's bases, checked."""
    basis = small.get("basis", "identity")
    level = small.get("level", 0)
    if not 0 <= level <= MAX_LEVEL:
        raise _Refused(f"level is {level}; expected 0 (the default) to {MAX_LEVEL}")
    if basis != MIXED:
        return basis, level or None, ()
    missing = [key for key in ("bases", "levels", "row_basis") if key not in headers]
    if missing:
        raise _Refused(f"it is mixed but has no {', '.join(repr(key) for key in missing)} array")
    names, levels = small["bases"], small["levels"]
    if not 1 <= len(names) <= MAX_BASES or MIXED in names:
        raise _Refused(f"bases is {names[:8]}; expected 1 to {MAX_BASES} names, none 'mixed'")
    if len(levels) != len(names):
        raise _Refused(f"it has {len(names)} bases but {len(levels)} levels")
    if not all(0 <= value <= MAX_LEVEL for value in levels):
        raise _Refused(f"levels is {levels[:8]}; expected each from 0 to {MAX_LEVEL}")
    return basis, None, tuple(zip(names, (value or None for value in levels), strict=True))


def _row_basis_problem(rows: int, count: int) -> str:
    return (
        f"row_basis must give each of the {rows} camera pixels one of the {count} bases, "
        "an index from 0"
    )


def _check_lengths(
    headers: dict, rows: int, cells: int, nonzeros: int, mixed: bool, count: int
) -> None:
    """The arrays' lengths against the shapes, from their headers: before any is read."""
    if headers["indices"][0] != (nonzeros,):
        raise _Refused(f"it has {nonzeros} values but {headers['indices'][0][0]} column indices")
    if headers["indptr"][0] != (rows + 1,):
        raise _Refused(
            f"indptr has {headers['indptr'][0][0]} entries; a matrix of {rows} rows needs "
            f"{rows + 1}"
        )
    if mixed and headers["row_basis"][0] != (rows,):
        raise _Refused(_row_basis_problem(rows, count))
    present = [key for key in ("global_functions", "global_weights") if key in headers]
    if len(present) == 1:
        raise _Refused(f"it has {present[0]!r} but not its partner; a global part needs both")
    if present:
        functions, weights = headers["global_functions"][0], headers["global_weights"][0]
        shapes = _global_shape_problem(functions, weights, rows, cells)
        if shapes:
            raise _Refused(shapes)


def _global_shape_problem(functions: tuple, weights: tuple, rows: int, cells: int) -> str:
    """What is wrong with a global part's shapes (W (m, n), G (r, m)), or ''."""
    m = functions[0]
    if not 1 <= m <= MAX_GLOBAL_FUNCTIONS or functions[1] != cells:
        return (
            f"global_functions has shape {list(functions)}; expected 1 to "
            f"{MAX_GLOBAL_FUNCTIONS} functions of the {cells} projector cells"
        )
    if tuple(weights) != (rows, m):
        return (
            f"global_weights has shape {list(weights)}; expected one weight per function for "
            f"each camera pixel, [{rows}, {m}]"
        )
    return ""


def _global_problem(functions, weights, rows: int, cells: int) -> str:
    """What is wrong with a global part (both or neither given, shapes, finite values), or ''."""
    if functions is None and weights is None:
        return ""
    if functions is None or weights is None:
        return "a global part needs both global_functions and global_weights"
    shapes = _global_shape_problem(np.shape(functions), np.shape(weights), rows, cells)
    if shapes:
        return shapes
    for name, values in (("global_functions", functions), ("global_weights", weights)):
        if not np.all(np.isfinite(values)):
            return f"{name} holds NaN or infinite values"
    return ""


def _memory(headers, rows, cells, projector, basis, bases) -> int:
    """Bytes a transport takes once read and used: its arrays (twice for a mixed one, whose
    rows are split per basis), float64 images for relighting and dual images, and a wavelet's
    level matrices (dense, a few times h² + w² float64)."""
    arrays = sum(math.prod(shape) * dtype.itemsize for shape, dtype in headers.values())
    images = 16 * (rows + cells)
    wavelets = [name for name, _ in bases] if basis == MIXED else [basis]
    side_matrices = 32 * (projector[0] ** 2 + projector[1] ** 2)
    levels = sum(side_matrices for name in wavelets if name != "identity")
    return arrays * (2 if basis == MIXED else 1) + images + levels


def _csr(data, indices, indptr, rows: int, cells: int) -> scipy.sparse.csr_matrix:
    """The CSR matrix, once its structure is checked in full (vectorised): scipy's own checks
    would not catch an out-of-range index, which its C++ products then follow."""
    nonzeros = len(data)
    if int(indptr[0]) != 0 or int(indptr[-1]) != nonzeros:
        raise _Refused(
            f"indptr runs from {int(indptr[0])} to {int(indptr[-1])}; it must run from 0 to "
            f"the {nonzeros} values"
        )
    falling = np.flatnonzero(indptr[1:] < indptr[:-1])
    if falling.size:
        raise _Refused(f"indptr decreases at row {int(falling[0])}; it must never decrease")
    if nonzeros:
        outside = np.flatnonzero((indices < 0) | (indices >= cells))
        if outside.size:
            where = int(outside[0])
            row = int(np.searchsorted(indptr, where, side="right")) - 1
            raise _Refused(
                f"column index {int(indices[where])} in row {row} is outside 0..{cells - 1} "
                f"({_count(outside.size, nonzeros, 'column indices')} out of range)"
            )
        bad = np.flatnonzero(~np.isfinite(data))
        if bad.size:
            row = int(np.searchsorted(indptr, int(bad[0]), side="right")) - 1
            raise _Refused(
                f"{_count(bad.size, nonzeros, 'values')} NaN or infinite (the first in row {row})"
            )
    index = np.int32 if max(nonzeros, rows, cells) < 2**31 else np.int64
    value = np.float64 if data.dtype.itemsize == 8 else np.float32
    return scipy.sparse.csr_matrix(
        (data.astype(value, copy=False), indices.astype(index), indptr.astype(index)),
        shape=(rows, cells),
    )


def _indices(values: np.ndarray, count: int, bound: int) -> bool:
    """Whether ``values`` is ``count`` integers, each in [0, bound)."""
    values = np.asarray(values)
    if values.shape != (count,) or not np.issubdtype(values.dtype, np.integer):
        return False
    return bool(np.all((values >= 0) & (values < bound)))


def _flat(image: np.ndarray, shape: tuple[int, int], what: str, where: str) -> np.ndarray:
    """``image`` as a flat float64 vector, if it is an image of ``shape`` (or its length)."""
    values = np.asarray(image, dtype=np.float64)
    if values.size != shape[0] * shape[1] or (values.ndim == 2 and values.shape != shape):
        raise DualpixError(
            f"{what} of shape {values.shape} does not match {where} {shape[1]}x{shape[0]}"
        )
    if not np.all(np.isfinite(values)):
        raise DualpixError(f"the {what} holds NaN or infinite values; give finite light")
    return values.ravel()


def _finite(image: np.ndarray, what: str) -> np.ndarray:
    """``image`` if every value is finite: a product of finite T and light can still overflow."""
    if not np.all(np.isfinite(image)):
        raise DualpixError(
            f"the {what} overflows (values beyond float64's range): the transport's "
            "coefficients are far too large; check the transport file"
        )
    return image


CHANNEL_NAMES = ("R", "G", "B")


def channel_paths(path: str | Path, channels: int) -> list[Path]:
    """``T.npz`` for one channel; ``T.R.npz``, ``T.G.npz``, ``T.B.npz`` for colour."""
    path = Path(path)
    if channels == 1:
        return [path]
    if channels != len(CHANNEL_NAMES):
        raise DualpixError(f"{channels} channels: only grey or R, G, B transports are stored")
    return [path.with_suffix(f".{name}{path.suffix}") for name in CHANNEL_NAMES]


def save_transports(path: str | Path, transports: list[LightTransport]) -> list[Path]:
    """Each channel's file (see :func:`channel_paths`), all renamed into place only once every
    one is written, so a failed write leaves none of them (nor a temporary) behind."""
    paths = channel_paths(path, len(transports))
    with ExitStack() as stack:
        for target, transport in zip(paths, transports, strict=True):
            transport._write(stack.enter_context(atomic_output(target)))
    return paths


def load_transports(path: str | Path) -> list[LightTransport]:
    """A grey transport file, or the R, G, B files that ``save_transports`` wrote for it."""
    path = Path(path)
    colour = channel_paths(path, len(CHANNEL_NAMES))
    if not path.is_file() and all(p.is_file() for p in colour):
        return [load_transport(p) for p in colour]
    return [load_transport(path)]


def stack_channels(images: list[np.ndarray]) -> np.ndarray:
    """One image per channel to (H, W) or (H, W, 3)."""
    return images[0] if len(images) == 1 else np.stack(images, axis=-1)
