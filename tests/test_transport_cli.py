"""Transport mode end to end through the CLI: simulated camera scan, T, validation, duals."""

import json

import h5py
import numpy as np
import pytest
import scipy.sparse
from PIL import Image
from scipy.ndimage import gaussian_filter

from dualpix.cli.command import main
from dualpix.reconstruction.metrics import psnr
from dualpix.reconstruction.transport.light_transport import load_transports

CAMERA = "camera://sim?scene=card&camera=40x40&interreflection=0"


def _dense(transport) -> np.ndarray:
    """T as a dense matrix: its sparse rows plus its global part G W, if it has one."""
    dense = transport.matrix.toarray().astype(np.float64)
    if transport.global_functions is not None:
        dense += transport.global_weights.astype(np.float64) @ transport.global_functions
    return dense


def _json(capsys) -> dict:
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def reconstructed(tmp_path_factory):
    """A 48x48-grid scan of the text card (700 patterns, 6 held out) and its transport."""
    folder = tmp_path_factory.mktemp("transport")
    scan, transport = folder / "scan.h5", folder / "T.npz"
    argv = ["scan", "transport", "--camera", CAMERA, "--size", "48", "--patterns", "700"]
    assert main([*argv, "--validation", "6", "--out", str(scan), "--quiet"]) == 0
    assert main(["reconstruct", str(scan), "--out", str(transport), "--quiet"]) == 0
    return folder, scan, transport


def test_scan_file_holds_camera_images_validation_and_truth(reconstructed):
    _, scan, _ = reconstructed
    with h5py.File(scan) as handle:
        assert handle.attrs["mode"] == b"transport"
        assert handle["positive"].shape == (700, 40, 40)
        assert handle["validation/positive"].shape == (6, 40, 40)
        assert handle["validation"].attrs["completed"] == 6
        assert handle["dark"].shape == handle["flood"].shape == (40, 40)
        assert handle["ground_truth/dual"].shape == (48, 48)


def test_transport_file_is_scipy_csr_and_validates_on_held_out_patterns(reconstructed, capsys):
    _, scan, transport = reconstructed
    matrix = scipy.sparse.load_npz(transport)
    assert matrix.format == "csr" and matrix.shape == (40 * 40, 48 * 48)
    assert matrix.dtype == np.float32
    assert main(["validate", str(transport), str(scan), "--json"]) == 0
    report = _json(capsys)
    assert report["patterns"] == 6
    assert report["relative_error"] < 0.005  # measured 0.003 % (700 patterns for 2304 cells)


def test_dual_image_of_the_text_card_is_readable(reconstructed, capsys):
    """The dual must keep the text: it beats the true dual with its text blurred away.

    Blurring the ground truth along the text lines by 1.5 cells (strokes are ~1-2 cells
    wide) keeps the card and the table but erases the letters; a dual that is closer to the
    truth than that keeps them. Measured: dual ~40 dB, blurred-text truth ~29 dB.
    """
    folder, scan, transport = reconstructed
    out = folder / "dual.npy"
    assert main(["dual", str(transport), "--out", str(out), "--out", str(folder / "d.png")]) == 0
    dual = np.load(out)
    with h5py.File(scan) as handle:
        truth = handle["ground_truth/dual"][()]
    blurred_text = gaussian_filter(truth, sigma=(0, 1.5))
    peak = truth.max()
    assert psnr(dual, truth, peak) > psnr(blurred_text, truth, peak) + 6.0
    assert Image.open(folder / "d.png").size == (48, 48)


def test_relight_is_t_l_and_dual_relighting_is_t_transpose_c(reconstructed):
    folder, _, transport = reconstructed
    (loaded,) = load_transports(transport)
    rng = np.random.default_rng(3)
    pattern = (rng.random((48, 48)) > 0.5).astype(np.uint8) * 255
    Image.fromarray(pattern).save(folder / "pattern.png")
    out = folder / "relit.npy"
    assert (
        main(
            ["relight", str(transport), "--pattern", str(folder / "pattern.png"), "--out", str(out)]
        )
        == 0
    )
    expected = _dense(loaded) @ (pattern.ravel() / 255.0)
    np.testing.assert_allclose(np.load(out).ravel(), expected, rtol=1e-5, atol=1e-6)
    camera_light = (rng.random((40, 40)) * 255).astype(np.uint8)
    Image.fromarray(camera_light).save(folder / "light.png")
    relit_dual, dual_lit = folder / "rd.npy", folder / "dl.npy"
    assert (
        main(
            [
                "relight",
                str(transport),
                "--pattern",
                str(folder / "light.png"),
                "--dual",
                "--out",
                str(relit_dual),
            ]
        )
        == 0
    )
    assert (
        main(["dual", str(transport), "--light", str(folder / "light.png"), "--out", str(dual_lit)])
        == 0
    )
    np.testing.assert_array_equal(np.load(relit_dual), np.load(dual_lit))
    expected = _dense(loaded).T @ (camera_light.ravel() / 255.0)
    np.testing.assert_allclose(np.load(dual_lit).ravel(), expected, rtol=1e-5, atol=1e-6)


def test_wrong_sizes_and_files_are_one_line_errors(reconstructed, capsys):
    folder, scan, transport = reconstructed
    Image.fromarray(np.zeros((10, 10), np.uint8)).save(folder / "small.png")
    assert (
        main(
            [
                "relight",
                str(transport),
                "--pattern",
                str(folder / "small.png"),
                "--out",
                str(folder / "x.png"),
            ]
        )
        == 2
    )
    assert "does not match the projector grid" in capsys.readouterr().err
    assert main(["reconstruct", str(scan), "--out", str(folder / "T.png")]) == 2
    assert "one --out FILE.npz" in capsys.readouterr().err
    assert main(["dual", str(scan), "--out", str(folder / "x.png")]) == 2
    assert "not a dualpix light transport file" in capsys.readouterr().err
    assert main(["reconstruct", str(scan), "--out", str(folder / "T0.npz"), "--sparsity", "0"]) == 2
    assert "--sparsity must be at least 1" in capsys.readouterr().err
    # more tents than a transport file may hold: refused before any work, not at load time
    argv = ["reconstruct", str(scan), "--out", str(folder / "T0.npz"), "--global-nodes", "65"]
    assert main(argv) == 2
    error = capsys.readouterr().err.strip()
    assert "--global-nodes 65 must be from 1 to 64" in error and "\n" not in error


def test_colour_scene_gives_one_transport_per_channel(tmp_path):
    scan, transport = tmp_path / "c.h5", tmp_path / "T.npz"
    camera = "camera://sim?scene=card&camera=16x16&interreflection=0&colour=1"
    argv = ["scan", "transport", "--camera", camera, "--size", "16", "--patterns", "120"]
    assert main([*argv, "--out", str(scan), "--quiet"]) == 0
    with h5py.File(scan) as handle:
        assert handle["positive"].shape == (120, 16, 16, 3)
    assert main(["reconstruct", str(scan), "--out", str(transport), "--quiet"]) == 0
    assert sorted(p.name for p in tmp_path.glob("T.*.npz")) == ["T.B.npz", "T.G.npz", "T.R.npz"]
    assert main(["dual", str(transport), "--out", str(tmp_path / "dual.npy")]) == 0
    dual = np.load(tmp_path / "dual.npy")
    assert dual.shape == (16, 16, 3)
    assert not np.allclose(dual[..., 0], dual[..., 2])  # the channels really differ


def test_integrated_camera_is_a_single_pixel_sensor_whose_image_is_the_dual(tmp_path, capsys):
    """Summing the camera's pixels gives y = (Tᵀ1)ᵀ s: the single-pixel image is the dual."""
    scan = tmp_path / "single.h5"
    camera = "camera://sim?scene=card&camera=24x24&interreflection=0"
    argv = ["scan", "single-pixel", "--sensor", camera, "--size", "16", "--ratio", "1"]
    assert main([*argv, "--out", str(scan), "--quiet"]) == 0
    out = tmp_path / "image.npy"
    command = ["reconstruct", str(scan), "--out", str(out), "--basis", "identity"]
    assert main([*command, "--solver", "omp", "--sparsity", "256"]) == 0
    with h5py.File(scan) as handle:
        truth = handle["ground_truth/image"][()]
    np.testing.assert_allclose(np.load(out), truth, rtol=1e-4, atol=1e-4 * truth.max())


def test_auto_basis_writes_a_mixed_transport_that_every_command_reads(tmp_path, capsys):
    """Interreflection on, sparse rows only: some pixels keep space, others take DB8, and the
    relit held-out photographs are closer than with either basis alone (measured 9.0 % against
    10.6 % in space and 28.5 % in DB8); the default global part does far better than all three
    (0.4 %); dual and relight read the mixed file."""
    scan = tmp_path / "ir.h5"
    camera = "camera://sim?scene=card&camera=24x24"
    argv = ["scan", "transport", "--camera", camera, "--size", "32", "--patterns", "300"]
    assert main([*argv, "--validation", "6", "--out", str(scan), "--quiet"]) == 0
    errors = {}
    for basis in ("identity", "db8", "auto", "global"):
        transport = tmp_path / f"T-{basis}.npz"
        command = ["reconstruct", str(scan), "--out", str(transport), "--json"]
        if basis != "global":
            command += ["--basis", basis, "--no-global-light"]
        assert main(command) == 0
        if basis != "global":
            pixels = _json(capsys)["pixels_per_basis"]
        else:
            capsys.readouterr()
        assert main(["validate", str(transport), str(scan), "--json"]) == 0
        errors[basis] = _json(capsys)["relative_error"]
    assert pixels["identity"] > 0 and pixels["db8"] > 0
    assert errors["auto"] < 0.95 * min(errors["identity"], errors["db8"])
    assert errors["global"] < 0.2 * errors["auto"]
    transport = tmp_path / "T-auto.npz"
    (loaded,) = load_transports(transport)
    assert loaded.basis == "mixed" and loaded.pixels_per_basis() == pixels
    assert main(["dual", str(transport), "--out", str(tmp_path / "dual.npy")]) == 0
    np.testing.assert_allclose(np.load(tmp_path / "dual.npy"), loaded.dual(), rtol=1e-6)
    pattern = (np.random.default_rng(4).random((32, 32)) > 0.5).astype(np.uint8) * 255
    Image.fromarray(pattern).save(tmp_path / "pattern.png")
    out = tmp_path / "relit.npy"
    command = ["relight", str(transport), "--pattern", str(tmp_path / "pattern.png")]
    assert main([*command, "--out", str(out)]) == 0
    np.testing.assert_allclose(np.load(out), loaded.relight(pattern / 255.0), rtol=1e-6)


def test_auto_basis_on_a_colour_scan_gives_one_mixed_file_per_channel(tmp_path, capsys):
    scan, transport = tmp_path / "c.h5", tmp_path / "T.npz"
    camera = "camera://sim?scene=card&camera=16x16&colour=1"
    argv = ["scan", "transport", "--camera", camera, "--size", "16", "--patterns", "150"]
    assert main([*argv, "--validation", "4", "--out", str(scan), "--quiet"]) == 0
    assert (
        main(["reconstruct", str(scan), "--out", str(transport), "--basis", "auto", "--quiet"]) == 0
    )
    assert [t.basis for t in load_transports(transport)] == ["mixed"] * 3
    assert main(["dual", str(transport), "--out", str(tmp_path / "dual.npy")]) == 0
    assert np.load(tmp_path / "dual.npy").shape == (16, 16, 3)
    assert main(["validate", str(transport), str(scan), "--json"]) == 0
    assert _json(capsys)["patterns"] == 4


def test_dual_image_of_the_corner_shows_its_interreflection(tmp_path, capsys):
    """The paper's Fig. 6: in the corner every bounce between walls and floor carries 20-40 %
    of the light, and the dual photograph Tᵀ1 holds it. The default (global part) comes close
    to the simulator's true Tᵀ1 (measured 5.0 %: the tents smooth the bounced light across the
    seams, where it changes abruptly on the grid); sparse rows alone leave it out (14.7 %)."""
    scan = tmp_path / "corner.h5"
    camera = "camera://sim?scene=corner&camera=24x24"
    argv = ["scan", "transport", "--camera", camera, "--size", "24", "--patterns", "300"]
    assert main([*argv, "--out", str(scan), "--quiet"]) == 0
    with h5py.File(scan) as handle:
        truth = handle["ground_truth/dual"][()]
    errors = {}
    for model, options in (("global", []), ("sparse", ["--no-global-light"])):
        transport = tmp_path / f"T-{model}.npz"
        command = ["reconstruct", str(scan), "--out", str(transport), "--quiet", *options]
        assert main(command) == 0
        out = tmp_path / f"dual-{model}.npy"
        assert main(["dual", str(transport), "--out", str(out)]) == 0
        dual = np.load(out)
        errors[model] = np.linalg.norm(dual - truth) / np.linalg.norm(truth)
    assert errors["global"] < 0.07 and errors["sparse"] > 2.5 * errors["global"]
