"""Damaged and hostile light transport files: each is one line naming the file, the problem
and the fix, never a crash, a traceback, a silent wrong result or gigabytes allocated; and a
transport is written whole or not at all."""

import dataclasses
import io
import subprocess
import sys
import tracemalloc
import zipfile
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse
from fuzzing import EDITS, FUZZ_SETTINGS, edited, write_fresh
from hypothesis import given, settings
from hypothesis import strategies as st
from transport_scans import known_transport_scan

from dualpix.cli.command import main
from dualpix.errors import DualpixError
from dualpix.io.acquisition_file import read_acquisition
from dualpix.reconstruction.transport import light_transport
from dualpix.reconstruction.transport.light_transport import (
    MIXED,
    LightTransport,
    load_transport,
    load_transports,
    save_transports,
)
from dualpix.reconstruction.transport.validation import validate

CAMERA, GRID = (3, 4), (4, 5)
ROWS, CELLS = 12, 20
FIX = "reconstruct it again from its scan"
FUZZ = settings(**FUZZ_SETTINGS)


def _matrix(seed: int = 0, cells: int = CELLS) -> scipy.sparse.csr_matrix:
    return scipy.sparse.random(
        ROWS, cells, density=0.3, random_state=seed, format="csr", dtype=np.float32
    )


def _mixed() -> LightTransport:
    """Rows alternately in space and in a one-level Haar basis of a 4 x 4 grid."""
    bases = (("identity", None), ("haar", 1))
    row_basis = (np.arange(ROWS) % 2).astype(np.uint8)
    return LightTransport(_matrix(1, 16), CAMERA, (4, 4), MIXED, bases=bases, row_basis=row_basis)


@pytest.fixture
def valid(tmp_path) -> Path:
    """A small identity transport, written by the real save."""
    path = tmp_path / "T.npz"
    LightTransport(_matrix(), CAMERA, GRID).save(path)
    return path


def _arrays(path: Path) -> dict[str, np.ndarray]:
    with np.load(path) as contents:
        return dict(contents)


def _rewritten(source: Path, target: Path, changes: dict) -> Path:
    """A copy of ``source`` with arrays replaced (None: removed), uncompressed; object arrays
    are pickled, as ``np.savez`` does."""
    arrays = _arrays(source)
    for key, value in changes.items():
        if value is None:
            del arrays[key]
        else:
            arrays[key] = value
    np.savez(target, **arrays)
    return target


def _set(array: np.ndarray, index: int, value) -> np.ndarray:
    array = array.copy()
    array[index] = value
    return array


def _refused(path: Path, match: str) -> str:
    """Loading ``path`` is one line, prefixed with the path, matching ``match``."""
    with pytest.raises(DualpixError, match=match) as caught:
        load_transport(path)
    message = str(caught.value)
    assert message.startswith(f"{path}: ") and "\n" not in message
    return message


DAMAGE = {
    "index -1": (lambda a: {"indices": _set(a["indices"], 3, -1)}, r"column index -1 in row 0 "),
    "index n": (
        lambda a: {"indices": _set(a["indices"], 30, CELLS)},
        r"column index 20 in row 4 is outside 0\.\.19 \(1 of the 72 column indices is out of",
    ),
    "index 2**31-1": (
        lambda a: {"indices": _set(a["indices"], 71, 2**31 - 1)},
        r"column index 2147483647 in row 11",
    ),
    "index 2**63 unsigned": (
        lambda a: {"indices": _set(a["indices"].astype(np.uint64), 0, 2**63)},
        r"column index 9223372036854775808 in row 0",
    ),
    "indptr decreasing": (
        lambda a: {"indptr": _set(a["indptr"], 5, 60)},
        r"indptr decreases at row 5; it must never decrease",
    ),
    "indptr short": (
        lambda a: {"indptr": a["indptr"][:-1]},
        r"indptr has 12 entries; a matrix of 12 rows needs 13",
    ),
    "indptr long": (
        lambda a: {"indptr": np.append(a["indptr"], 72)},
        r"indptr has 14 entries; a matrix of 12 rows needs 13",
    ),
    "indptr start": (lambda a: {"indptr": a["indptr"] + 1}, r"indptr runs from 1 to 73"),
    "indptr end": (lambda a: {"indptr": _set(a["indptr"], -1, 71)}, r"indptr runs from 0 to 71"),
    "NaN": (
        lambda a: {"data": _set(a["data"], 10, np.nan)},
        r"1 of the 72 values is NaN or infinite \(the first in row 1\)",
    ),
    "inf": (
        lambda a: {"data": _set(_set(a["data"], 50, np.inf), 51, -np.inf)},
        r"2 of the 72 values are NaN or infinite \(the first in row 8\)",
    ),
    "camera negative": (
        lambda a: {"camera_shape": np.array([-64, -64])},
        r"camera_shape is \[-64, -64\]; expected two sides from 1 to",
    ),
    "camera zero": (
        lambda a: {"camera_shape": np.array([0, 4]), "shape": np.array([0, 20])},
        r"camera_shape is \[0, 4\]",
    ),
    "projector negative": (
        lambda a: {"projector_shape": np.array([-4, -5])},
        r"projector_shape is \[-4, -5\]",
    ),
    "camera three sides": (
        lambda a: {"camera_shape": np.array([3, 4, 1])},
        r"array 'camera_shape' has shape \(3,\); expected two integers",
    ),
    "camera mismatch": (
        lambda a: {"camera_shape": np.array([4, 4])},
        r"its matrix shape \[12, 20\] does not match camera \[4, 4\] x projector \[4, 5\] "
        r"\(expected \[16, 20\]\)",
    ),
    "shape mismatch": (
        lambda a: {"shape": np.array([12, 21])},
        r"its matrix shape \[12, 21\] does not match camera \[3, 4\]",
    ),
    "data pickled": (
        lambda a: {"data": a["data"].astype(object)},
        r"array 'data' holds Python objects \(a pickle\), which are never loaded",
    ),
    "camera_shape pickled": (
        lambda a: {"camera_shape": np.array([3, 4], dtype=object)},
        r"array 'camera_shape' holds Python objects",
    ),
    "data integers": (
        lambda a: {"data": a["data"].astype(np.int64)},
        r"array 'data' is int64, not floating-point numbers",
    ),
    "data complex": (
        lambda a: {"data": a["data"].astype(np.complex128)},
        r"array 'data' is complex128, not floating-point numbers",
    ),
    "indices floats": (
        lambda a: {"indices": a["indices"].astype(np.float64)},
        r"array 'indices' is float64, not integers",
    ),
    "data 2-D": (
        lambda a: {"data": a["data"].reshape(1, -1)},
        r"array 'data' has shape \(1, 72\); expected 1 dimension",
    ),
    "data short": (
        lambda a: {"data": a["data"][:-1]},
        r"it has 71 values but 72 column indices",
    ),
    "no camera_shape": (lambda a: {"camera_shape": None}, r"it has no 'camera_shape' array"),
    "no data": (lambda a: {"data": None}, r"it has no 'data' array"),
    "csc": (
        lambda a: {"format": np.bytes_(b"csc")},
        r"its matrix format is 'csc'; only 'csr' is read",
    ),
    "basis with a newline": (
        lambda a: {"basis": np.str_("db8\n")},
        r"array 'basis' holds 'db8\\n', not a basis name",
    ),
    "level negative": (lambda a: {"level": np.int64(-3)}, r"level is -3; expected 0"),
    "level huge": (lambda a: {"level": np.int64(2**40)}, r"level is 1099511627776; expected 0"),
}


@pytest.mark.parametrize("case", list(DAMAGE))
def test_each_damage_is_one_specific_line(valid, tmp_path, case):
    changes, match = DAMAGE[case]
    bad = _rewritten(valid, tmp_path / "bad.npz", changes(_arrays(valid)))
    message = _refused(bad, f"not a dualpix light transport file: {match}")
    assert message.endswith(FIX)


MIXED_DAMAGE = {
    "row_basis out of range": (
        {"row_basis": np.full(ROWS, 2, np.uint8)},
        r"row_basis must give each of the 12 camera pixels one of the 2 bases",
    ),
    "row_basis short": (
        {"row_basis": np.zeros(ROWS - 1, np.uint8)},
        r"row_basis must give each of the 12 camera pixels one of the 2 bases",
    ),
    "row_basis floats": ({"row_basis": np.zeros(ROWS)}, r"array 'row_basis' is float64"),
    "levels short": ({"levels": np.zeros(1, np.int64)}, r"it has 2 bases but 1 levels"),
    "levels negative": ({"levels": np.array([0, -1])}, r"levels is \[0, -1\]"),
    "no bases": ({"bases": None}, r"it is mixed but has no 'bases' array"),
    "bases mixed": ({"bases": np.array(["identity", "mixed"])}, r"none 'mixed'"),
    "bases 2-D": ({"bases": np.array([["identity", "haar"]])}, r"'bases' has shape \(1, 2\)"),
}


@pytest.mark.parametrize("case", list(MIXED_DAMAGE))
def test_damaged_mixed_transports_are_one_specific_line(tmp_path, case):
    path = tmp_path / "T.npz"
    _mixed().save(path)
    changes, match = MIXED_DAMAGE[case]
    _refused(_rewritten(path, tmp_path / "bad.npz", changes), match)


def test_empty_truncated_and_foreign_files_are_one_line(valid, tmp_path):
    raw = valid.read_bytes()
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"")
    _refused(bad, r"not a dualpix light transport file: the file is empty \(0 bytes\)")
    for size in (1, 4, 30, 100, len(raw) // 2, len(raw) - 22, len(raw) - 1):
        bad.write_bytes(raw[:size])
        _refused(bad, r"not a \.npz \(zip\) archive, or truncated \(File is not a zip file\)")
    for foreign in (b"\x89HDF\r\n\x1a\n" + bytes(100), b"not a transport\n" * 10):
        bad.write_bytes(foreign)
        _refused(bad, r"not a \.npz \(zip\) archive")
    with pytest.raises(DualpixError, match="no such file; check the path"):
        load_transport(tmp_path / "none.npz")


def test_a_changed_byte_is_caught_by_the_archive_checksum(valid, tmp_path):
    """An uncompressed archive holds the values verbatim: one flipped bit in them would be a
    silently wrong transport, but every member is read to its end, so its CRC is checked."""
    arrays = _arrays(valid)
    stored = tmp_path / "stored.npz"
    np.savez(stored, **arrays)
    raw = bytearray(stored.read_bytes())
    at = raw.find(arrays["data"].tobytes())
    raw[at + 5] ^= 0x01
    stored.write_bytes(bytes(raw))
    _refused(stored, r"array 'data' is damaged \(Bad CRC-32 for file 'data\.npy'\)")
    compressed = bytearray(valid.read_bytes())
    with zipfile.ZipFile(valid) as archive:
        info = archive.getinfo("data.npy")
    compressed[info.header_offset + 30 + len(info.filename) + 40] ^= 0xFF
    (tmp_path / "deflated.npz").write_bytes(bytes(compressed))
    _refused(tmp_path / "deflated.npz", r"array 'data' is damaged \(")


def _npy_header(shape: tuple[int, ...], descr: str) -> bytes:
    stream = io.BytesIO()
    header = {"descr": descr, "fortran_order": False, "shape": shape}
    np.lib.format.write_array_header_1_0(stream, header)
    return stream.getvalue()


def test_huge_promises_are_refused_before_anything_is_allocated(valid, tmp_path, monkeypatch):
    # a header promising 2**40 values that are not there: refused from the header and the
    # member's size alone
    arrays = _arrays(valid)
    bomb = tmp_path / "bomb.npz"
    with zipfile.ZipFile(bomb, "w") as archive:
        for key, value in arrays.items():
            if key != "data":
                with archive.open(f"{key}.npy", "w") as member:
                    np.lib.format.write_array(member, value)
        archive.writestr("data.npy", _npy_header((2**40,), "<f4"))
    tracemalloc.start()
    try:
        _refused(bomb, r"array 'data' is \d+ bytes in the archive but its header promises 4398")
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 2**20
    # shapes whose images (or a wavelet's level matrices) would not fit in memory
    monkeypatch.setattr(light_transport, "memory_budget", lambda: 4 << 30)
    huge = {"projector_shape": np.array([2**20, 2**20]), "shape": np.array([12, 2**40])}
    message = _refused(
        _rewritten(valid, tmp_path / "cells.npz", huge),
        r"this transport would take 16\.0 TiB of memory \(72 nonzeros, 12 camera pixels, "
        r"1099511627776 projector cells\), more than the 4\.0 GiB",
    )
    assert "not a dualpix" not in message and message.endswith("pattern grid")
    tall = {"projector_shape": np.array([65536, 16]), "shape": np.array([12, 2**20])}
    tall["basis"] = np.str_("db8")
    _refused(_rewritten(valid, tmp_path / "tall.npz", tall), r"would take 128\.0 GiB")
    # the stored arrays' own budget, from their headers
    monkeypatch.setattr(light_transport, "memory_budget", lambda: 500)
    _refused(valid, r"its arrays would take \d+ bytes of memory, more than the 500 bytes")
    monkeypatch.setattr(light_transport, "memory_budget", lambda: 1000)
    _refused(valid, r"would take 1\.\d KiB of memory \(72 nonzeros, 12 camera pixels, 20 ")


def test_files_of_other_writers_and_dtypes_still_load(valid, tmp_path):
    """A scipy.sparse.save_npz file with the shapes added (no basis: identity), float64
    values, 64-bit or unsigned indices and big-endian arrays are all valid transports."""
    arrays = _arrays(valid)
    matrix = scipy.sparse.csr_matrix((arrays["data"], arrays["indices"], arrays["indptr"]))
    light = np.random.default_rng(0).random(CELLS)
    expected = matrix.toarray() @ light
    variants = {
        "scipy": {"basis": None, "level": None},
        "float64": {"data": arrays["data"].astype(np.float64)},
        "int64": {"indices": arrays["indices"].astype(np.int64)},
        "unsigned": {"indptr": arrays["indptr"].astype(np.uint32)},
        "big-endian": {
            k: arrays[k].astype(arrays[k].dtype.newbyteorder(">"))
            for k in ("data", "indices", "indptr", "camera_shape")
        },
    }
    for name, changes in variants.items():
        loaded = load_transport(_rewritten(valid, tmp_path / f"{name}.npz", changes))
        assert loaded.basis == "identity" and loaded.camera_shape == CAMERA
        np.testing.assert_allclose(loaded.relight(light).ravel(), expected, rtol=1e-6)


# --- the commands -------------------------------------------------------------------------


def _scan(path: Path, truth: np.ndarray) -> Path:
    """A noise-free transport scan of a known T (CAMERA x GRID) with 4 held-out patterns."""
    return known_transport_scan(path, truth, GRID, CAMERA, 30, 4, seed=2)


@pytest.fixture
def commands(valid, tmp_path):
    """A scan of the valid transport, a pattern and a camera light for it."""
    from PIL import Image

    truth = load_transport(valid).matrix.toarray()
    scan = _scan(tmp_path / "scan.h5", truth)
    pattern, light = tmp_path / "pattern.png", tmp_path / "light.png"
    Image.fromarray(np.full(GRID, 200, np.uint8)).save(pattern)
    Image.fromarray(np.full(CAMERA, 100, np.uint8)).save(light)
    return scan, pattern, light


def _argvs(transport: Path, scan: Path, pattern: Path, light: Path, out: Path) -> list[list]:
    return [
        ["relight", str(transport), "--pattern", str(pattern), "--out", str(out)],
        ["relight", str(transport), "--pattern", str(light), "--dual", "--out", str(out)],
        ["dual", str(transport), "--out", str(out)],
        ["dual", str(transport), "--light", str(light), "--out", str(out)],
        ["validate", str(transport), str(scan)],
    ]


def test_commands_on_the_valid_transport_work(valid, commands, tmp_path, capsys):
    for argv in _argvs(valid, *commands, tmp_path / "out.npy"):
        assert main(argv) == 0, argv
    assert "0.00 %" in capsys.readouterr().out  # validate: the scan is of this very T


@pytest.mark.parametrize("case", ["index n", "index 2**31-1", "index -1", "NaN", "indptr end"])
def test_commands_on_a_damaged_transport_exit_2_with_one_line(
    valid, commands, tmp_path, capsys, case
):
    bad = _rewritten(valid, tmp_path / "bad.npz", DAMAGE[case][0](_arrays(valid)))
    out = tmp_path / "out.npy"
    for argv in _argvs(bad, *commands, out):
        assert main(argv) == 2, argv
        captured = capsys.readouterr()
        assert captured.out == ""
        assert captured.err.startswith(f"dualpix: error: {bad}: not a dualpix light transport")
        assert captured.err.count("\n") == 1 and "Traceback" not in captured.err
        assert not out.exists()


def test_relight_of_an_out_of_range_index_in_a_fresh_process_exits_2(valid, commands, tmp_path):
    """In its own process, so that a regression (scipy following the index: a segfault)
    fails this test rather than the whole run."""
    bad = _rewritten(valid, tmp_path / "bad.npz", DAMAGE["index 2**31-1"][0](_arrays(valid)))
    argv = _argvs(bad, *commands, tmp_path / "out.png")[0]
    result = subprocess.run(
        [sys.executable, "-m", "dualpix", *argv], capture_output=True, text=True, timeout=60
    )
    assert result.returncode == 2, result.stderr
    assert result.stderr.count("\n") == 1 and "column index 2147483647" in result.stderr


def test_validate_refuses_non_finite_values_instead_of_printing_them(valid, commands):
    scan = read_acquisition(commands[0])
    (transport,) = load_transports(valid)
    assert validate([transport], scan).relative_error < 1e-6
    dark = np.zeros(CAMERA, np.float32)
    dark[1, 2] = np.inf
    with pytest.raises(DualpixError, match=r"held-out pattern 0 or the dark frame holds NaN"):
        validate([transport], dataclasses.replace(scan, dark=dark))
    held_out = scan.validation
    black = dataclasses.replace(held_out, positive=np.zeros_like(held_out.positive))
    with pytest.raises(DualpixError, match=r"the held-out photographs are black"):
        validate([transport], dataclasses.replace(scan, validation=black, dark=None))
    huge = LightTransport(transport.matrix.astype(np.float64) * 1e200, CAMERA, GRID)
    with pytest.raises(DualpixError, match=r"overflowed \(values beyond float64's range\)"):
        validate([huge], scan)
    with pytest.raises(DualpixError, match=r"the pattern holds NaN or infinite values"):
        transport.relight(np.full(GRID, np.nan))


# --- fuzzing ------------------------------------------------------------------------------


def _loads_or_refuses(path: Path) -> None:
    """The reader's contract: a transport that works, or one DualpixError line."""
    try:
        transport = load_transport(path)
    except DualpixError as error:
        message = str(error)
        assert message.startswith(f"{path}: ") and "\n" not in message
        return
    rows, cells = transport.matrix.shape
    try:
        relit, dual = transport.relight(np.ones(cells)), transport.dual()
    except DualpixError as error:  # e.g. an unknown wavelet, named on first use
        assert "\n" not in str(error)
        return
    assert relit.size == rows and dual.size == cells
    assert np.all(np.isfinite(relit)) and np.all(np.isfinite(dual))


def _sources(folder: Path) -> list[Path]:
    """A transport in one basis and a mixed one, as the real save writes them."""
    paths = [folder / "identity.npz", folder / "mixed.npz"]
    LightTransport(_matrix(), CAMERA, GRID).save(paths[0])
    _mixed().save(paths[1])
    return paths


def test_fuzzed_transport_files_load_or_are_refused_in_one_line(tmp_path):
    """2,000 files, each one of the two transports with up to three bytes set, inserted or
    deleted, or cut short: a zip directory, a local header, a deflate stream or a CRC hit."""
    raws = [path.read_bytes() for path in _sources(tmp_path)]
    target = tmp_path / "fuzzed.npz"
    seen = []

    @FUZZ
    @given(st.integers(0, 1), EDITS)
    def check(which, edits):
        write_fresh(target, edited(raws[which], edits))
        _loads_or_refuses(target)
        seen.append(which)

    check()
    assert len(seen) >= 2000 and 0 < sum(seen) < len(seen)


CASTS = (np.int8, np.uint8, np.int32, np.int64, np.uint64, np.float16, np.float32, np.float64)
CASTS += (np.complex64, np.bool_)
SPECIAL = (np.nan, np.inf, -np.inf, -1, 0, 1, 2, 3, 15, 16, 19, 20, 72, 2**31, 2**32, 2**63 - 1)
REMOVE, CAST, RESHAPE, REPLACE, SHORTEN = range(5)


def _changes(keys: list[str]):
    """Per array 3 bytes (kind, a, b): mostly kept (kind % 40 of 5 or more); else removed, cast
    to CASTS[a], made 2-D, value a replaced by SPECIAL[b], or shortened by one."""
    size = 3 * len(keys)
    return st.binary(min_size=size, max_size=size).map(
        lambda raw: [
            (raw[i] % 40, raw[i + 1], raw[i + 2] % len(SPECIAL)) for i in range(0, size, 3)
        ]
    )


def _changed(value: np.ndarray, change) -> np.ndarray | None:
    kind, a, b = change
    numeric = value.dtype.kind in "iuf"
    if kind == REMOVE:
        return None
    if kind == CAST and numeric:
        with np.errstate(all="ignore"):
            return value.astype(CASTS[a % len(CASTS)])
    if kind == RESHAPE:
        return value.reshape((1, -1) if a % 2 else (-1, 1)) if value.size else value.reshape(1, 1)
    if kind == SHORTEN and value.ndim == 1:
        return value[:-1]
    if kind == REPLACE and numeric and value.ndim == 1 and value.size:
        wide = value.astype(np.float64 if value.dtype.kind == "f" else object)
        wide[a % value.size] = SPECIAL[b]
        with np.errstate(all="ignore"):
            try:
                return (
                    wide.astype(value.dtype)
                    if value.dtype.kind == "f"
                    else np.array(
                        [int(v) for v in wide], dtype=np.int64 if min(wide) < 0 else np.uint64
                    )
                )
            except (OverflowError, ValueError, TypeError):
                return value
    return value


def test_fuzzed_transport_arrays_load_or_are_refused_in_one_line(tmp_path):
    """1,000 well-formed archives of wrong arrays (removed, cast, made 2-D, a value replaced,
    shortened): the checks past the zip layer, which byte edits rarely reach (the CRC)."""
    sources = [_arrays(path) for path in _sources(tmp_path)]
    keys = [sorted(arrays) for arrays in sources]
    target = tmp_path / "fuzzed.npz"
    strategy = st.one_of(
        st.tuples(st.just(0), _changes(keys[0])), st.tuples(st.just(1), _changes(keys[1]))
    )

    @settings(FUZZ, max_examples=1000)  # beside the 2,000 byte edits: the file stays ~15 s
    @given(strategy)
    def check(drawn):
        which, changes = drawn
        kept = {
            k: _changed(sources[which][k], c) for k, c in zip(keys[which], changes, strict=True)
        }
        archive = io.BytesIO()
        np.savez(archive, **{key: value for key, value in kept.items() if value is not None})
        write_fresh(target, archive.getvalue())
        _loads_or_refuses(target)

    check()


# --- writing ------------------------------------------------------------------------------


def _big(density: float, seed: int = 0) -> LightTransport:
    matrix = scipy.sparse.random(
        200, 300, density=density, random_state=seed, format="csr", dtype=np.float32
    )
    return LightTransport(matrix, (10, 20), (15, 20))


def test_a_full_disk_leaves_no_transport_and_no_temporary(tiny_disk):
    target = tiny_disk / "T.npz"
    with pytest.raises(DualpixError, match=r"cannot write .*T\.npz: No space left on device"):
        _big(0.5).save(target)
    assert list(tiny_disk.iterdir()) == []
    small = LightTransport(_matrix(), CAMERA, GRID)
    small.save(target)
    with pytest.raises(DualpixError, match="No space left on device"):
        _big(0.5).save(target)
    assert [p.name for p in tiny_disk.iterdir()] == ["T.npz"]
    assert (load_transport(target).matrix != small.matrix).nnz == 0  # the old file, whole


def test_colour_transports_land_all_three_or_none(tiny_disk):
    channels = [_big(0.08, seed) for seed in range(3)]
    channels[0].save(tiny_disk / "one.npz")  # one channel fits, three do not
    assert 3 * (tiny_disk / "one.npz").stat().st_size > 64 * 1024
    (tiny_disk / "one.npz").unlink()
    with pytest.raises(DualpixError, match="No space left on device"):
        save_transports(tiny_disk / "T.npz", channels)
    assert list(tiny_disk.iterdir()) == []


def test_save_writes_under_the_name_given(tmp_path):
    """numpy appends .npz to a name without it; the writer passes an open file instead, so
    the temporary is renamed to exactly the name asked for and nothing else is left."""
    transport = LightTransport(_matrix(), CAMERA, GRID)
    for name in ("T.npz", "T.dat"):
        transport.save(tmp_path / name)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["T.dat", "T.npz"]
    assert (load_transport(tmp_path / "T.dat").matrix != transport.matrix).nnz == 0
    paths = save_transports(tmp_path / "C.npz", [transport] * 3)
    assert sorted(p.name for p in tmp_path.glob("C.*")) == ["C.B.npz", "C.G.npz", "C.R.npz"]
    assert len(load_transports(tmp_path / "C.npz")) == 3 and all(p.is_file() for p in paths)
