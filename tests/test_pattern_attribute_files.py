"""Pattern-family attributes in acquisition files: checked in one line, the stored rows the
truth, files from other tools and from before the families still read."""

import h5py
import numpy as np
import pytest

from dualpix.cli.command import main
from dualpix.errors import DualpixError
from dualpix.io.acquisition_file import read_acquisition
from dualpix.io.acquisition_writer import AcquisitionWriter
from dualpix.patterns import PatternSet, bernoulli_signs, pack_signs
from dualpix.reconstruction.operators import PatternOperator, acquisition_operator

SHAPE = (8, 8)


def _file(path, patterns, completed=None):
    """A noise-free single-pixel file of a random image under ``patterns`` (a set or rows)."""
    signs = patterns.signs() if isinstance(patterns, PatternSet) else patterns
    image = np.random.default_rng(0).random(SHAPE[0] * SHAPE[1])
    y = signs.astype(np.float64) @ image
    stored = patterns if isinstance(patterns, PatternSet) else pack_signs(patterns)
    with AcquisitionWriter(path, "single-pixel", SHAPE, 3, stored) as writer:
        writer.write_dataset("dark", np.float32(0.0))
        writer.write_dataset("flood", np.float32(image.sum()))
        for value in y[:completed]:
            writer.append(
                np.float32((image.sum() + value) / 2), np.float32((image.sum() - value) / 2)
            )
    return path


def _vd(path):
    return _file(path, PatternSet("hadamard-vd", SHAPE, 30, seed=3, share=0.4))


def _set(name, value):
    return lambda handle: handle.attrs.__setitem__(name, value)


CORPUS = [
    (_set("pattern_kind", ""), "pattern_kind is ''"),
    (_set("pattern_kind", np.int64(3)), "pattern_kind is None"),
    (lambda h: h.attrs.__delitem__("pattern_order"), "pattern_order is None"),
    (_set("pattern_order", "diagonal"), "pattern_order is 'diagonal'"),
    (_set("pattern_order", np.float64(1.0)), "pattern_order is None"),
    (lambda h: h.attrs.__delitem__("pattern_share"), "pattern_share is None"),
    (_set("pattern_share", "half"), "pattern_share is 'half'"),
    (_set("pattern_share", np.float64(np.inf)), "pattern_share is inf"),
    (_set("pattern_share", np.float64(2.0)), "share 2.0 must be between 0 and 1"),
    (_set("pattern_shape", np.array([8, 12])), "powers of two, not 12x8"),
    (_set("count", np.int64(10**9)), "has 63 hadamard-vd patterns"),
    (_set("count", np.int64(-5)), "count is -5"),
    (_set("seed", np.int64(-1)), "seed -1 must be"),
]


@pytest.mark.parametrize(("change", "expected"), CORPUS)
def test_bad_pattern_attributes_are_one_line(tmp_path, change, expected):
    path = _vd(tmp_path / "hostile.h5")
    with h5py.File(path, "r+") as handle:
        change(handle)
    with pytest.raises(DualpixError) as error:
        read_acquisition(path)
    message = str(error.value)
    assert expected in message and "\n" not in message and str(path) in message


def test_rows_that_differ_from_the_parameters_are_used_as_stored(tmp_path, capsys):
    path = _vd(tmp_path / "edited.h5")
    with h5py.File(path, "r+") as handle:
        rows = handle["patterns"][()]
        rows[17] = pack_signs(bernoulli_signs(1, SHAPE, 1))[0]
        handle["patterns"][...] = rows
        y = np.unpackbits(rows, axis=1, count=64).astype(np.float64) * 2 - 1
        flood = float(handle["flood"][()])
        image = np.random.default_rng(0).random(64)
        handle["positive"][...] = (flood + y @ image) / 2
        handle["negative"][...] = (flood - y @ image) / 2
    acquisition = read_acquisition(path)
    assert acquisition.fast_patterns is None
    assert "stored pattern 17 is not row 17" in acquisition.pattern_note
    operator = acquisition_operator(acquisition, np.float64)
    assert isinstance(operator, PatternOperator)
    np.testing.assert_allclose(operator.forward(image), acquisition.differential(), atol=1e-4)
    assert main(["reconstruct", str(path), "--out", str(tmp_path / "x.npy")]) == 0
    warnings = [line for line in capsys.readouterr().err.splitlines() if "warning" in line]
    assert len(warnings) == 1 and "dense matrix" in warnings[0]
    resume = ["scan", "single-pixel", "--out", str(path), "--resume", "--quiet"]
    assert main([*resume, "--sensor", "sim://?scene=camera", "--projector", "offscreen"]) == 2
    assert "stored pattern 17 is not row 17 of seed 3 (hadamard-vd)" in capsys.readouterr().err


@pytest.mark.parametrize("family", ["hadamard", "hadamard-scrambled", "hadamard-vd"])
def test_a_partial_scan_checks_only_its_completed_rows(tmp_path, family):
    whole = PatternSet(family, SHAPE, 40, seed=3, share=0.5)
    path = _file(tmp_path / "partial.h5", whole, 12)
    with h5py.File(path, "r+") as handle:
        handle["patterns"][30] = 0  # not yet measured: not what reconstruction uses
    acquisition = read_acquisition(path)
    assert acquisition.completed == 12 and acquisition.fast_patterns.count == 12
    np.testing.assert_array_equal(acquisition.fast_patterns.signs(), whole.signs(0, 12))
    assert acquisition_operator(acquisition).shape == (12, 64)


def test_rows_from_another_tool_read_and_reconstruct(tmp_path, capsys):
    rows = np.random.default_rng(5).choice(np.array([-1, 1], np.int8), size=(30, 64))
    path = _file(tmp_path / "other.h5", rows)
    with h5py.File(path, "r+") as handle:
        handle.attrs["pattern_kind"] = "fourier-binarised"
    acquisition = read_acquisition(path)
    assert acquisition.pattern_set is None and acquisition.pattern_note is None
    np.testing.assert_array_equal(acquisition.signs(np.int8), rows)
    assert main(["reconstruct", str(path), "--out", str(tmp_path / "x.npy")]) == 0
    capsys.readouterr()
    assert main(["scan", "single-pixel", "--out", str(path), "--resume", "--quiet"]) == 2
    error = capsys.readouterr().err
    assert "'fourier-binarised' patterns were made by another tool" in error


def test_a_file_from_before_the_families_reads_unchanged(tmp_path):
    # what the writer made before pattern families: bernoulli kind, seed, packed rows
    rows = bernoulli_signs(3, SHAPE, 20)
    path = _file(tmp_path / "old.h5", rows)
    with h5py.File(path, "r") as handle:
        assert set(handle.attrs) >= {"pattern_kind", "seed"}
        assert "pattern_order" not in handle.attrs
    acquisition = read_acquisition(path)
    assert acquisition.pattern_set == PatternSet("bernoulli", SHAPE, 20, seed=3)
    assert acquisition.fast_patterns is None
    np.testing.assert_array_equal(acquisition.signs(np.int8), rows)
