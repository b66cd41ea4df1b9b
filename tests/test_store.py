"""The acquisition file: round trips, crash safety, minimal files and one-line errors."""

import os
import signal
import subprocess
import sys
import textwrap

import h5py
import numpy as np
import pytest

from dualpix.errors import DualpixError
from dualpix.io.acquisition_file import read_acquisition
from dualpix.io.acquisition_writer import FLUSH_PATTERNS, AcquisitionWriter
from dualpix.patterns import bernoulli_signs, pack_signs


def _write(path, count=100, shape=(8, 8), seed=5, measured=None):
    signs = bernoulli_signs(seed, shape, count)
    rng = np.random.default_rng(0)
    values = rng.random((count, 2)).astype(np.float32)
    with AcquisitionWriter(path, "single-pixel", shape, seed, pack_signs(signs)) as writer:
        for up, down in values[: count if measured is None else measured]:
            writer.append(up, down)
    return signs, values


def test_round_trip_keeps_patterns_measurements_and_attributes(tmp_path):
    path = tmp_path / "scan.h5"
    signs, values = _write(path)
    acquisition = read_acquisition(path)
    assert acquisition.mode == "single-pixel"
    assert acquisition.pattern_shape == (8, 8)
    assert (acquisition.seed, acquisition.count, acquisition.completed) == (5, 100, 100)
    np.testing.assert_array_equal(acquisition.signs(np.int8), signs)
    np.testing.assert_array_equal(acquisition.positive, values[:, 0])
    expected = values[:, 0].astype(np.float64) - values[:, 1]
    np.testing.assert_array_equal(acquisition.differential(), expected)
    with h5py.File(path) as handle:
        assert handle.attrs["format"] == b"dualpix-acquisition"  # fixed-length, not in the heap
        assert handle.attrs["pattern_kind"] == b"bernoulli"
        assert handle["patterns"].dtype == np.uint8


def test_partial_scan_reads_only_completed_patterns(tmp_path):
    path = tmp_path / "partial.h5"
    _, values = _write(path, count=100, measured=70)
    acquisition = read_acquisition(path)
    assert acquisition.completed == 70
    assert len(acquisition.positive) == len(acquisition.patterns) == 70
    np.testing.assert_array_equal(acquisition.negative, values[:70, 1])


def test_file_survives_sigkill_of_its_writer(tmp_path):
    """Everything flushed before the kill is readable; `completed` never counts unwritten data."""
    path = tmp_path / "killed.h5"
    script = textwrap.dedent(
        f"""
        import sys, time
        import numpy as np
        from dualpix.patterns import bernoulli_signs, pack_signs
        from dualpix.io.acquisition_writer import AcquisitionWriter
        signs = bernoulli_signs(1, (8, 8), 1000)
        writer = AcquisitionWriter({str(path)!r}, "single-pixel", (8, 8), 1, pack_signs(signs))
        for i in range(150):
            writer.append(float(i), -float(i))
        print("ready", flush=True)
        time.sleep(60)
        """
    )
    child = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout.readline().strip() == "ready"
    finally:
        os.kill(child.pid, signal.SIGKILL)
        child.wait()
    acquisition = read_acquisition(path)
    assert acquisition.completed == 2 * FLUSH_PATTERNS
    np.testing.assert_array_equal(acquisition.positive, np.arange(128, dtype=np.float32))


def test_file_with_only_required_attributes_of_other_integer_types_reads(tmp_path):
    path = tmp_path / "minimal.h5"
    signs = bernoulli_signs(2, (4, 6), 10)
    with h5py.File(path, "w") as handle:
        handle.attrs["format"] = np.bytes_(b"dualpix-acquisition")
        handle.attrs["mode"] = "single-pixel"
        handle.attrs["pattern_kind"] = "bernoulli"
        handle.attrs["version"] = np.uint8(1)
        handle.attrs["seed"] = np.int16(2)
        handle.attrs["count"] = np.int32(10)
        handle.attrs["completed"] = np.uint64(9)
        handle.attrs["pattern_shape"] = np.array([4, 6], dtype=np.int32)
        handle["patterns"] = pack_signs(signs)
        handle["positive"] = np.ones(10)
        handle["negative"] = np.zeros(10)
    acquisition = read_acquisition(path)
    assert acquisition.completed == 9
    np.testing.assert_array_equal(acquisition.signs(np.int8), signs[:9])


def _corrupt(path, change):
    _write(path, count=20)
    with h5py.File(path, "a") as handle:
        change(handle)


def _set(name, value):
    def change(handle):
        handle.attrs[name] = value

    return change


def _replace(name, data):
    def change(handle):
        del handle[name]
        handle[name] = data

    return change


def _delete(name):
    def change(handle):
        del handle[name]

    return change


def _poison(handle):
    handle["positive"][3] = np.nan


@pytest.mark.parametrize(
    ("change", "expected"),
    [
        (_set("format", "something-else"), "format attribute"),
        (_set("version", 2), "version 2"),
        (_set("mode", "video"), "mode is 'video'"),
        (_set("pattern_kind", ""), "pattern_kind is ''"),
        (_set("pattern_kind", "hadamard"), "pattern_order is None"),
        (_set("seed", 1.5), "'seed' is missing or not an integer"),
        (_set("completed", 0), "no pattern completed"),
        (_set("pattern_shape", np.array([8])), "pattern_shape"),
        (_delete("negative"), "'negative' is missing"),
        (_replace("patterns", np.zeros((20, 3), np.uint8)), "patterns has shape (20, 3)"),
        (_replace("positive", np.zeros(5, np.float32)), "positive has shape (5,)"),
        (_poison, "positive[3] is NaN"),
    ],
)
def test_malformed_files_give_one_line_errors(tmp_path, change, expected):
    path = tmp_path / "bad.h5"
    _corrupt(path, change)
    with pytest.raises(DualpixError) as error:
        read_acquisition(path)
    message = str(error.value)
    assert expected in message
    assert "\n" not in message and str(path) in message


def test_missing_and_non_hdf5_files_are_named(tmp_path):
    with pytest.raises(DualpixError, match="no such file"):
        read_acquisition(tmp_path / "absent.h5")
    text = tmp_path / "notes.h5"
    text.write_text("not hdf5")
    with pytest.raises(DualpixError, match="not an HDF5 file"):
        read_acquisition(text)


def test_writer_refuses_more_patterns_than_planned(tmp_path):
    signs = bernoulli_signs(0, (4, 4), 2)
    with AcquisitionWriter(tmp_path / "f.h5", "single-pixel", (4, 4), 0, pack_signs(signs)) as w:
        w.append(1.0, 0.0)
        w.append(1.0, 0.0)
        with pytest.raises(DualpixError, match="already measured"):
            w.append(1.0, 0.0)


def test_completed_beyond_count_is_refused(tmp_path):
    path = tmp_path / "over.h5"
    _corrupt(path, _set("completed", 21))
    with pytest.raises(DualpixError, match=r"completed \(21\) exceeds count \(20\)"):
        read_acquisition(path)
