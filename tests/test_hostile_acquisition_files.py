"""Damaged and hostile acquisition files and scan configs: each is one line, never a traceback,
a crash, a silent wrong result or gigabytes allocated.

The corpus is made here, case by case, with h5py; the fuzzers mutate a valid file's bytes and
write arbitrary TOML; damaged files are read in a process of their own, so that a crash in the
HDF5 library would fail the test instead of ending the run.
"""

import select
import subprocess
import sys
import textwrap
import time

import h5py
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dualpix.cli.command import main
from dualpix.errors import DualpixError
from dualpix.io.acquisition_file import read_acquisition
from dualpix.io.acquisition_writer import AcquisitionWriter
from dualpix.patterns import PatternSet

SHAPE = (8, 8)
FUZZ = settings(
    max_examples=2000,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)


def _valid(path, count=20, completed=20, validation=4):
    rows = PatternSet("bernoulli", SHAPE, count, 1)
    held = PatternSet("bernoulli", SHAPE, validation, 1, count)
    with AcquisitionWriter(
        path, "single-pixel", SHAPE, 1, rows, (), validation_patterns=held
    ) as writer:
        writer.write_dataset("dark", np.float32(0.1))
        writer.write_dataset("flood", np.float32(32.0))
        for i in range(completed):
            writer.append(np.float32(i + 1.0), np.float32(0.5))
        for _ in range(validation):
            writer.append_validation(np.float32(2.0), np.float32(1.0))
    return path


def _replace(name, data=None, **create):
    def change(handle):
        del handle[name]
        handle.create_dataset(name, data=data, **create)

    return change


def _sparse_grid(side: int, rows: int):
    """A tiny file that claims a huge grid: consistent, unallocated patterns."""

    def change(handle):
        width = (side * side + 7) // 8
        handle.attrs.modify("pattern_shape", np.array([side, side]))
        for group in (handle, handle["validation"]):
            del group["patterns"]
            group.create_dataset("patterns", shape=(rows, width), dtype=np.uint8, chunks=True)

    return change


def _external_negative(handle):
    del handle["negative"]
    handle["negative"] = h5py.ExternalLink("missing.h5", "/negative")


def _patterns_over_255(handle):
    values = handle["patterns"][()].astype(np.uint16)
    values[3, 1] = 700
    del handle["patterns"]
    handle.create_dataset("patterns", data=values)


def _patterns_as_float_with_nan(handle):
    values = handle["patterns"][()].astype(np.float32)
    values[0, 0] = np.nan
    del handle["patterns"]
    handle.create_dataset("patterns", data=values)


CORPUS = [
    (_replace("positive", np.float32(1.0)), "positive has shape ()"),
    (_replace("positive", np.array([b"a"] * 20)), "positive is of type |S1; expected numbers"),
    (
        _replace("positive", np.zeros(20, dtype=[("a", "f4"), ("b", "i4")])),
        "positive is of type",
    ),
    (_replace("patterns", np.void(b"\x01" * 16)), "patterns are of type |V16"),
    (_replace("patterns", np.array([b"x" * 8] * 20)), "patterns are of type |S8"),
    (_external_negative, "negative is a link to elsewhere"),
    (_patterns_over_255, "patterns hold values outside 0..255"),
    (_patterns_as_float_with_nan, "patterns are of type float32"),
    (_sparse_grid(100_000, 20), "has a side over 8192"),
    (_sparse_grid(4000, 8), "16,000,000 cells, more than a 4K projector's 8,294,400"),
    (_replace("dark", np.zeros(3, np.float32)), "dark has shape (3,)"),
    (_replace("flood", np.float32(np.nan)), "flood holds NaN"),
    (lambda h: h.attrs.__setitem__("pattern_shape", "8x8"), "pattern_shape must be two positive"),
    (lambda h: h.attrs.modify("completed", 21), r"completed (21) exceeds count (20)"),
]


@pytest.mark.parametrize(("change", "expected"), CORPUS)
def test_a_hostile_file_is_one_line(tmp_path, change, expected):
    path = _valid(tmp_path / "hostile.h5")
    with h5py.File(path, "r+") as handle:
        change(handle)
    started = time.perf_counter()
    with pytest.raises(DualpixError) as error:
        read_acquisition(path)
    message = str(error.value)
    assert expected in message and "\n" not in message and str(path) in message
    assert time.perf_counter() - started < 5  # nothing large was read


def test_a_file_too_big_for_memory_is_refused_before_it_is_read(tmp_path, monkeypatch):
    """24 patterns of a 2880 x 2880 grid (a 4K DMD's cells): 24 MB of packed bits on disk,
    783 MiB once unpacked."""
    monkeypatch.setattr("dualpix.io.acquisition_file.memory_budget", lambda: 256 << 20)
    path = _valid(tmp_path / "huge.h5")
    with h5py.File(path, "r+") as handle:
        _sparse_grid(2880, 20)(handle)
    with pytest.raises(DualpixError, match=r"needs about 783\.1 MiB of memory, more than the 256"):
        read_acquisition(path)


def test_reconstructing_a_hostile_file_is_one_line_on_stderr(tmp_path, capsys):
    path = _valid(tmp_path / "hostile.h5")
    with h5py.File(path, "r+") as handle:
        _patterns_over_255(handle)
    assert main(["reconstruct", str(path), "--out", str(tmp_path / "x.npy")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "outside 0..255" in err and "Traceback" not in err


@pytest.mark.parametrize("size", [0, 1, 100, 4000, 12000])
def test_empty_and_truncated_files_are_one_line(tmp_path, size):
    whole = _valid(tmp_path / "whole.h5").read_bytes()
    path = tmp_path / "cut.h5"
    path.write_bytes(whole[:size])
    with pytest.raises(DualpixError, match=r"not an HDF5 file|damaged|no pattern|missing"):
        read_acquisition(path)


def test_a_file_a_running_scan_holds_reads_what_it_has_counted(tmp_path):
    path = tmp_path / "running.h5"
    writer = textwrap.dedent(
        f"""
        import sys, time
        import numpy as np
        from dualpix.io.acquisition_writer import AcquisitionWriter
        from dualpix.patterns import PatternSet
        w = AcquisitionWriter(
            {str(path)!r}, "single-pixel", (8, 8), 1, PatternSet("bernoulli", (8, 8), 100, 1)
        )
        for i in range(70):
            w.append(float(i), 0.5)
        w.flush()
        print("ready", flush=True)
        sys.stdin.readline()
        """
    )
    child = subprocess.Popen(
        [sys.executable, "-c", writer], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
    )
    try:
        assert child.stdout.readline().strip() == "ready"
        acquisition = read_acquisition(path)
        assert acquisition.completed == 70
        np.testing.assert_array_equal(acquisition.positive, np.arange(70, dtype=np.float32))
    finally:
        child.communicate("\n", timeout=30)


READER = """
import sys
from dualpix.errors import DualpixError
from dualpix.io.acquisition_file import read_acquisition
for line in sys.stdin:
    try:
        read_acquisition(line.strip())
        code = 0
    except DualpixError as error:
        code = 1 if "\\n" not in str(error) else 2
    except BaseException:
        code = 2
    print(code, flush=True)
"""


@pytest.fixture(scope="module")
def reader():
    """A process of its own that reads the files it is sent: a crash or a hang in the HDF5
    library fails the example instead of ending the test run."""
    child = subprocess.Popen(
        [sys.executable, "-c", READER], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
    )

    def read(path) -> int:
        """0: read, 1: a one-line DualpixError, 2: anything else, -1: crashed or no answer
        within 30 s."""
        child.stdin.write(f"{path}\n")
        child.stdin.flush()
        ready, _, _ = select.select([child.stdout], [], [], 30)
        answer = child.stdout.readline() if ready else ""
        return int(answer) if answer.strip() else -1

    yield read
    child.stdin.close()
    child.wait(timeout=30)


@pytest.fixture(scope="module")
def valid_bytes(tmp_path_factory):
    return _valid(tmp_path_factory.mktemp("fuzz") / "valid.h5").read_bytes()


VALID_LENGTH = 20000
"""an upper bound on the valid file's size: edits past its end are clipped"""


@FUZZ
@given(edits=st.binary(min_size=3, max_size=18), length=st.none() | st.integers(0, VALID_LENGTH))
def test_fuzzed_acquisition_files_read_or_are_one_line(
    valid_bytes, reader, tmp_path, edits, length
):
    """Each three bytes of ``edits`` set one byte: two give its place, one its value."""
    damaged = bytearray(valid_bytes)
    for at in range(0, len(edits) - 2, 3):
        damaged[(edits[at] << 8 | edits[at + 1]) * 7 % len(damaged)] = edits[at + 2]
    path = tmp_path / f"fuzzed-{len(edits)}-{length}.h5"
    path.unlink(missing_ok=True)
    path.write_bytes(bytes(damaged[:length]))
    assert reader(path) in (0, 1), path
    path.unlink()


TOML_VALUES = st.recursive(
    st.none().map(lambda _: "true")
    | st.integers(-(10**30), 10**30).map(str)
    | st.floats(allow_nan=True).map(lambda v: repr(v).replace("nan", "nan").replace("inf", "inf"))
    | st.text(max_size=20).map(lambda s: '"' + s.replace("\\", "").replace('"', "") + '"'),
    lambda inner: st.lists(inner, max_size=3).map(lambda v: "[" + ", ".join(v) + "]"),
    max_leaves=4,
)
TOML_KEYS = st.sampled_from(
    [
        "size",
        "patterns",
        "ratio",
        "seed",
        "validation",
        "sensor",
        "repeats",
        "wait",
        "region",
        "preview",
        "overwrite",
        "resume",
        "unknown",
        "out",
        "projector",
    ]
)


@pytest.fixture(scope="module")
def scan_parser():
    from dualpix.cli.command import _build_parser

    return _build_parser()


@FUZZ
@given(
    lines=st.lists(
        st.tuples(TOML_KEYS, TOML_VALUES).map(lambda kv: f"{kv[0]} = {kv[1]}")
        | st.text(max_size=30),
        max_size=5,
    )
)
def test_fuzzed_scan_configs_are_valid_or_one_line(tmp_path, scan_parser, lines):
    from dualpix.cli.config import apply_scan_config

    config = tmp_path / "scan.toml"
    config.write_text("\n".join(lines), encoding="utf-8", errors="replace")
    argv = ["scan", "single-pixel", "--config", str(config), "--out", str(tmp_path / "s.h5")]
    args = scan_parser.parse_args(argv)
    try:
        apply_scan_config(args.options_parser, args)
    except DualpixError as error:
        assert "\n" not in str(error)
