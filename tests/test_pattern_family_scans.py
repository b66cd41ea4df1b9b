"""Scans with every pattern family, through the command line on the simulator: the file
records the family, the stored rows are the family's, resume makes the same rows, and
reconstruction reads them back."""

import json

import h5py
import numpy as np
import pytest

from dualpix.cli.command import main
from dualpix.io.acquisition_file import read_acquisition
from dualpix.patterns import PatternSet, bernoulli_signs, pack_signs
from dualpix.reconstruction.operators import (
    HadamardOperator,
    PatternOperator,
    acquisition_operator,
)

SENSOR = "sim://?scene=camera&noise=off"
FAMILIES = [
    ("hadamard", []),
    ("hadamard", ["--order", "cake-cutting"]),
    ("hadamard-scrambled", []),
    ("hadamard-vd", ["--pattern-share", "0.25"]),
]


def _scan(path, family, extra=(), size="16", patterns="40", mode="single-pixel", device=None):
    device = device or ["--sensor", SENSOR]
    argv = ["scan", mode, *device, "--size", size, "--patterns", patterns, "--seed", "4"]
    argv += ["--pattern-family", family, *extra, "--out", str(path), "--quiet"]
    return main(argv)


def _truth(path) -> np.ndarray:
    with h5py.File(path, "r") as handle:
        return handle["ground_truth/image"][()]


@pytest.mark.parametrize(("family", "extra"), FAMILIES, ids=lambda v: "-".join(v) or "_")
def test_a_scan_stores_the_family_s_rows_and_its_parameters(tmp_path, family, extra):
    path = tmp_path / "scan.h5"
    assert _scan(path, family, extra) == 0
    acquisition = read_acquisition(path)
    patterns = acquisition.pattern_set
    assert patterns.family == family and patterns.seed == 4 and patterns.count == 40
    assert acquisition.attrs["pattern_kind"] == family
    if "--order" in extra:
        assert acquisition.attrs["pattern_order"] == "cake-cutting"
    if family == "hadamard-vd":
        assert acquisition.attrs["pattern_share"] == 0.25
    np.testing.assert_array_equal(acquisition.patterns, pack_signs(patterns.signs()))
    assert acquisition.fast_patterns == patterns and acquisition.pattern_note is None
    # noise off: y₊ − y₋ is S x for the scene's cell means, through the fast operator too
    truth = _truth(path).ravel()
    operator = acquisition_operator(acquisition, np.float64)
    assert isinstance(operator, HadamardOperator)
    np.testing.assert_allclose(
        acquisition.differential(), operator.forward(truth.astype(np.float64)), atol=2e-3
    )


def test_single_pixel_reconstruction_of_a_hadamard_scan(tmp_path, capsys):
    path = tmp_path / "scan.h5"
    assert _scan(path, "hadamard-scrambled", patterns="120") == 0
    out = tmp_path / "image.npy"
    assert main(["reconstruct", str(path), "--out", str(out), "--json"]) == 0
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert report["patterns"] == 120
    image = np.load(out)
    truth = _truth(path)
    assert image.shape == (16, 16)
    assert np.corrcoef(image.ravel(), truth.ravel())[0, 1] > 0.8


def test_bernoulli_scans_are_unchanged(tmp_path):
    path = tmp_path / "scan.h5"
    assert _scan(path, "bernoulli") == 0
    with h5py.File(path, "r") as handle:
        assert handle.attrs["pattern_kind"] == b"bernoulli"
        assert "pattern_order" not in handle.attrs and "pattern_share" not in handle.attrs
        np.testing.assert_array_equal(
            handle["patterns"][()], pack_signs(bernoulli_signs(4, (16, 16), 40))
        )
    acquisition = read_acquisition(path)
    assert acquisition.fast_patterns is None
    assert isinstance(acquisition_operator(acquisition), PatternOperator)


def test_resume_makes_the_same_rows_and_measurements(tmp_path, capsys):
    whole, cut = tmp_path / "whole.h5", tmp_path / "cut.h5"
    extra = ["--pattern-share", "0.3"]
    assert _scan(whole, "hadamard-vd", extra) == 0
    assert _scan(cut, "hadamard-vd", extra) == 0
    with h5py.File(cut, "r+") as handle:  # as if killed after 7 patterns
        handle.attrs["completed"] = 7
        handle["positive"][7:] = np.nan
        handle["negative"][7:] = np.nan
    argv = ["scan", "single-pixel", "--out", str(cut), "--resume", "--quiet", "--json"]
    assert main(argv) == 0
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert report["resumed_from"] == 7 and report["measured"] == 40
    assert report["pattern_family"] == "hadamard-vd"  # from the file
    with h5py.File(whole, "r") as want, h5py.File(cut, "r") as got:
        for name in ("patterns", "positive", "negative"):
            np.testing.assert_array_equal(got[name][()], want[name][()], err_msg=name)


def test_resume_refuses_another_family(tmp_path, capsys):
    path = tmp_path / "scan.h5"
    assert _scan(path, "hadamard") == 0
    capsys.readouterr()
    argv = ["scan", "single-pixel", "--out", str(path), "--resume", "--size", "16"]
    argv += ["--patterns", "40", "--seed", "4", "--pattern-family", "hadamard-scrambled"]
    assert main(argv) == 2
    error = capsys.readouterr().err.strip()
    assert "holds 40 hadamard (sequency) patterns of 16x16" in error
    assert "not 40 hadamard-scrambled patterns" in error and "\n" not in error


def test_transport_scan_with_scrambled_rows_keeps_bernoulli_held_out_rows(tmp_path, capsys):
    path = tmp_path / "transport.h5"
    device = ["--camera", "camera://sim?scene=card&camera=16x16", "--validation", "5"]
    # every row of H_64 but the all-ones one, which the flood gives: T is determined
    assert (
        _scan(path, "hadamard-scrambled", size="8", patterns="63", mode="transport", device=device)
        == 0
    )
    acquisition = read_acquisition(path)
    assert acquisition.fast_patterns == PatternSet("hadamard-scrambled", (8, 8), 63, seed=4)
    np.testing.assert_array_equal(
        acquisition.validation.patterns, pack_signs(bernoulli_signs(4, (8, 8), 5, start=63))
    )
    out = tmp_path / "T.npz"
    assert main(["reconstruct", str(path), "--out", str(out), "--json"]) == 0
    capsys.readouterr()
    assert main(["validate", str(out), str(path), "--json"]) == 0
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert report["patterns"] == 5
    assert report["relative_error"] < 0.03  # measured 0.0096 (Bernoulli rows: 0.023)


def test_toml_config_chooses_the_family(tmp_path):
    config = tmp_path / "scan.toml"
    config.write_text('pattern-family = "hadamard"\norder = "cake-cutting"\n')
    path = tmp_path / "scan.h5"
    argv = ["scan", "single-pixel", "--sensor", SENSOR, "--size", "8", "--patterns", "10"]
    assert main([*argv, "--config", str(config), "--out", str(path), "--quiet"]) == 0
    patterns = read_acquisition(path).pattern_set
    assert (patterns.family, patterns.order) == ("hadamard", "cake-cutting")


@pytest.mark.parametrize(
    ("options", "message"),
    [
        (["--pattern-family", "hadamard", "--size", "24x16"], "powers of two, not 24x16"),
        (["--pattern-family", "hadamard-vd", "--size", "12"], "powers of two, not 12x12"),
        (["--pattern-family", "fourier", "--size", "16"], "unknown pattern family 'fourier'"),
        (["--order", "cake-cutting", "--size", "16"], "--order orders hadamard"),
        (["--pattern-family", "hadamard", "--order", "spiral", "--size", "16"], "'spiral'"),
        (["--pattern-family", "hadamard", "--pattern-share", "0.2", "--size", "16"], "share"),
        (["--pattern-family", "hadamard", "--size", "4", "--ratio", "1"], "has 15 hadamard"),
    ],
)
def test_impossible_family_options_are_one_line(tmp_path, capsys, options, message):
    argv = ["scan", "single-pixel", "--sensor", SENSOR, *options, "--out", str(tmp_path / "s.h5")]
    if "--ratio" not in options:
        argv += ["--patterns", "5"]
    assert main(argv) == 2
    error = capsys.readouterr().err.strip()
    assert message in error and "\n" not in error
    assert not (tmp_path / "s.h5").exists()


def test_a_scrambled_scan_of_any_grid_size(tmp_path):
    path = tmp_path / "scan.h5"
    assert _scan(path, "hadamard-scrambled", size="12x10", patterns="30") == 0
    acquisition = read_acquisition(path)
    assert acquisition.fast_patterns.length == 128
    assert acquisition_operator(acquisition).shape == (30, 120)


def test_demo_with_a_family(tmp_path, capsys):
    argv = ["demo", "--size", "16", "--ratio", "0.3", "--pattern-family", "hadamard"]
    assert main([*argv, "--out-dir", str(tmp_path), "--json"]) == 0
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert report["pattern_family"] == "hadamard" and report["planned"] == 77
    assert report["psnr_db"] > 15


def test_bit_plane_frames_show_the_family_s_halves(tmp_path):
    path = tmp_path / "planes.h5"
    projector = ["--sensor", SENSOR, "--projector", "offscreen?bitplanes=24"]
    assert _scan(path, "hadamard-scrambled", patterns="50", device=projector) == 0
    acquisition = read_acquisition(path)
    assert acquisition.attrs["projector_mode"] == "bitplanes"
    truth = _truth(path).ravel().astype(np.float64)
    predicted = acquisition_operator(acquisition, np.float64).forward(truth)
    np.testing.assert_allclose(acquisition.differential(), predicted, atol=2e-3)
