"""Validation beyond random halves: structured patterns (any images, shown as grey levels) and
the flood frame, measured, stored, read back with checks, and compared with T l."""

import json

import h5py
import numpy as np
import pytest
import scipy.sparse

from dualpix.cli.command import main
from dualpix.display.projector import shown_levels
from dualpix.display.spec import open_projector
from dualpix.errors import DualpixError
from dualpix.io.acquisition_file import read_acquisition
from dualpix.io.acquisition_writer import AcquisitionWriter
from dualpix.io.images import load_image, save_image
from dualpix.patterns import bernoulli_signs, halves, pack_signs
from dualpix.reconstruction.transport.light_transport import LightTransport
from dualpix.reconstruction.transport.validation import validate

GRID = (16, 16)
CAMERA = "camera://sim?scene=card&camera=24x24"
GAMMA_SPEC = "offscreen?gamma=2.2&black=0.1&white=0.9"


def _pattern_folder(folder):
    """A photograph-like ramp (8-bit PNG), half planes, a spot and a checker."""
    folder.mkdir()
    y, x = np.mgrid[: GRID[0], : GRID[1]]
    save_image(folder / "ramp.png", (x + y) / (GRID[0] + GRID[1] - 2))
    np.save(folder / "half.npy", (x < GRID[1] // 2).astype(np.float32))
    np.save(folder / "spot.npy", ((y - 5) ** 2 + (x - 9) ** 2 <= 4).astype(np.float32))
    np.save(folder / "checker.npy", ((y // 4 + x // 4) % 2).astype(np.float32))
    (folder / "notes.txt").write_text("not an image: ignored")
    return folder


def _scan_argv(out, *extra, patterns=8) -> list[str]:
    """A small transport scan of the card (16x16 grid, 24x24 camera)."""
    argv = ["scan", "transport", "--camera", CAMERA, "--size", "16", "--patterns", str(patterns)]
    return [*argv, "--out", str(out), "--quiet", *extra]


@pytest.fixture(scope="module")
def scan(tmp_path_factory):
    """A card scan with interreflection and four structured patterns."""
    folder = tmp_path_factory.mktemp("scan")
    patterns = _pattern_folder(folder / "patterns")
    out = folder / "scan.h5"
    held_out = ["--validation", "4", "--validation-patterns", str(patterns)]
    assert main(_scan_argv(out, *held_out, patterns=160)) == 0
    return out


def _validate_json(transport, scan, capsys) -> dict:
    assert main(["validate", str(transport), str(scan), "--json"]) == 0
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


def test_structured_patterns_are_stored_as_shown_and_read_back(scan):
    folder = scan.parent / "patterns"
    acquisition = read_acquisition(scan)
    structured = acquisition.structured
    assert structured.names == ["checker", "half", "ramp", "spot"]
    assert structured.patterns.shape == (4, *GRID) and structured.images.shape == (4, 24, 24)
    ramp = load_image(folder / "ramp.png")  # 8-bit codes: levels a projector shows as they are
    np.testing.assert_array_equal(structured.patterns[2], ramp)
    np.testing.assert_array_equal(structured.patterns[1], np.load(folder / "half.npy"))
    assert acquisition.validation is not None and len(acquisition.validation.positive) == 4


def test_validate_is_small_for_a_good_transport_and_large_without_global_light(
    scan, tmp_path, capsys
):
    good, direct = tmp_path / "good.npz", tmp_path / "direct.npz"
    assert main(["reconstruct", str(scan), "--out", str(good)]) == 0
    assert main(["reconstruct", str(scan), "--out", str(direct), "--no-global-light"]) == 0
    capsys.readouterr()
    good_report = _validate_json(good, scan, capsys)
    direct_report = _validate_json(direct, scan, capsys)
    assert [p["name"] for p in good_report["structured"]] == ["checker", "half", "ramp", "spot"]
    assert good_report["patterns"] == 4 and good_report["relative_error"] < 0.1
    assert max(p["relative_error"] for p in good_report["structured"]) < 0.1
    assert good_report["flood_error"] < 0.01
    # the card's interreflection is global light: a direct-only T misses it under every light
    assert direct_report["flood_error"] > 0.1 > 10 * good_report["flood_error"]
    for good_one, direct_one in zip(
        good_report["structured"], direct_report["structured"], strict=True
    ):
        assert direct_one["relative_error"] > 2 * good_one["relative_error"]
    assert main(["validate", str(good), str(scan)]) == 0
    out = capsys.readouterr().out
    assert "4 structured patterns" in out and "  spot: relative error " in out
    assert "flood: relative error " in out


def _transport(matrix, camera) -> LightTransport:
    return LightTransport(scipy.sparse.csr_matrix(matrix), camera, GRID)


def _known_scan(path, truth, camera, dark=0.25):
    """A noise-free scan of a known T (images T l + dark) with three structured patterns and
    no random held-out ones."""
    signs = bernoulli_signs(1, GRID, 8)
    rng = np.random.default_rng(4)
    levels = np.round(rng.random((3, *GRID)) * 255).astype(np.float32) / 255
    with AcquisitionWriter(
        path,
        "transport",
        GRID,
        1,
        pack_signs(signs),
        measurement_shape=camera,
        structured=(["a", "b", "c"], levels),
    ) as writer:
        writer.write_dataset("dark", np.full(camera, dark, np.float32))
        writer.write_dataset("flood", (truth.sum(axis=1) + dark).reshape(camera))
        for row in signs:
            up, down = halves(row, GRID)
            writer.append(
                (truth @ up.ravel()).reshape(camera), (truth @ down.ravel()).reshape(camera)
            )
        for grey in levels:
            writer.append_structured((truth @ grey.ravel() + dark).reshape(camera))
    return levels


def test_structured_and_flood_errors_are_those_of_the_transport(tmp_path):
    camera = (5, 6)
    truth = np.random.default_rng(2).random((30, GRID[0] * GRID[1])).astype(np.float32)
    path = tmp_path / "known.h5"
    _known_scan(path, truth, camera)
    acquisition = read_acquisition(path)
    exact = validate([_transport(truth, camera)], acquisition)
    assert exact.patterns == 0 and exact.relative_error is None
    assert [e.name for e in exact.structured] == ["a", "b", "c"]
    assert max(e.relative_error for e in exact.structured) < 1e-5
    assert exact.flood.relative_error < 1e-5
    scaled = validate([_transport(truth * 1.1, camera)], acquisition)
    for error in (*scaled.structured, scaled.flood):
        assert error.relative_error == pytest.approx(0.1, rel=1e-4)
        assert error.psnr_db < exact.structured[0].psnr_db


def test_a_stopped_structured_series_resumes_without_a_gap(scan, tmp_path, capsys):
    copy = tmp_path / "stopped.h5"
    copy.write_bytes(scan.read_bytes())
    with h5py.File(copy, "r+") as handle:
        group = handle["validation/structured"]
        group["images"][1:] = np.nan  # killed after the first image, with a count not synced
        group.attrs["completed"] = 3
    argv = ["scan", "transport", "--camera", CAMERA, "--out", str(copy), "--resume", "--json"]
    assert main(argv) == 0
    captured = capsys.readouterr()
    assert "completed lowered from 3 to 1" in captured.err
    assert json.loads(captured.out.strip().splitlines()[-1])["structured"] == 4
    with h5py.File(copy, "r") as got, h5py.File(scan, "r") as want:
        for name in ("patterns", "names", "images"):
            name = f"validation/structured/{name}"
            np.testing.assert_array_equal(got[name][()], want[name][()], err_msg=name)


def _refused(argv, capsys) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    return err


@pytest.mark.parametrize(
    ("make", "expected"),
    [
        (
            lambda d: np.save(d / "big.npy", np.zeros((16, 20))),
            "is 20x16, not the pattern grid's 16x16",
        ),
        (lambda d: (d / "readme.txt").write_text("x"), "no images in it"),
        (
            lambda d: np.save(d / "bright.npy", np.full((16, 16), 2.0)),
            "outside the light levels 0..1",
        ),
        (lambda d: np.save(d / "black.npy", np.zeros((16, 16))), "is black"),
    ],
)
def test_bad_pattern_folders_are_refused_before_anything_is_measured(
    tmp_path, capsys, make, expected
):
    folder = tmp_path / "patterns"
    folder.mkdir()
    make(folder)
    out = tmp_path / "scan.h5"
    err = _refused(_scan_argv(out, "--validation-patterns", str(folder)), capsys)
    assert expected in err and not out.exists()


def test_resume_with_a_pattern_folder_is_refused(scan, tmp_path, capsys):
    err = _refused(
        [
            "scan",
            "transport",
            "--out",
            str(scan),
            "--resume",
            "--validation-patterns",
            str(tmp_path),
        ],
        capsys,
    )
    assert "leave --validation-patterns out" in err


def _edit_structured(path, change):
    with h5py.File(path, "r+") as handle:
        change(handle["validation/structured"])


def _replace(group, name, data):
    del group[name]
    group[name] = data


@pytest.mark.parametrize(
    ("change", "expected"),
    [
        (
            lambda g: _replace(g, "patterns", np.zeros((3, 16, 15), np.float32)),
            "patterns has shape",
        ),
        (lambda g: _replace(g, "patterns", np.full((3, 16, 16), 1.5, np.float32)), "outside 0..1"),
        (lambda g: _replace(g, "patterns", np.zeros((3, 16, 16), np.uint8)), "float grey levels"),
        (lambda g: _replace(g, "names", np.array([b"a", b"b"])), "names has shape"),
        (lambda g: _replace(g, "images", np.zeros((3, 5, 5), np.float32)), "images has shape"),
        (lambda g: g["images"].__setitem__(1, np.inf), "images[1] is NaN or infinite"),
        (lambda g: g.attrs.__setitem__("completed", 7), "completed is 7, outside 0..3"),
        (lambda g: g.attrs.__setitem__("completed", 1.5), "'validation/structured/completed'"),
        (lambda g: g.__delitem__("names"), "'validation/structured/names' is missing"),
        (lambda g: _replace(g, "images", h5py.SoftLink("/flood")), "link to elsewhere"),
    ],
)
def test_damaged_structured_datasets_are_one_line_errors(tmp_path, change, expected):
    path = tmp_path / "known.h5"
    _known_scan(path, np.ones((30, GRID[0] * GRID[1]), np.float32) / 256, (5, 6))
    _edit_structured(path, change)
    with pytest.raises(DualpixError) as error:
        read_acquisition(path)
    message = str(error.value)
    assert expected in message and "\n" not in message
    if "NaN or infinite" not in expected:  # resuming takes a row it cannot read as unmeasured
        with pytest.raises(DualpixError, match="validation/structured") as error:
            AcquisitionWriter.reopen(path)
        assert "\n" not in str(error.value)


def test_a_scan_without_held_out_patterns_is_refused_by_validate(tmp_path, capsys):
    out = tmp_path / "bare.h5"
    assert main(_scan_argv(out)) == 0
    transport = tmp_path / "t.npz"
    _transport(np.zeros((24 * 24, 256), np.float32), (24, 24)).save(transport)
    err = _refused(["validate", str(transport), str(out)], capsys)
    assert "--validation-patterns DIR" in err


def test_grey_levels_are_shown_linearly_as_8_bit_codes():
    levels = np.linspace(0, 1, GRID[0] * GRID[1], dtype=np.float32).reshape(GRID)
    shown = shown_levels(levels)
    np.testing.assert_array_equal(shown * 255, np.round(levels * 255))
    # exact without gamma; with it the frame buffer's 8-bit encoding leaves up to half a code
    cases = (("offscreen", 1.0, 0, 1, 1e-6), (GAMMA_SPEC, 2.2, 0.1, 0.9, 0.01))
    for spec, gamma, black, white, tolerance in cases:
        with open_projector(spec) as projector:
            placement = projector.place(GRID)
            projector.show(levels)
            light = placement.cell_means(projector.read_frame()) ** gamma  # as a display shows
            np.testing.assert_allclose(light, black + (white - black) * shown, atol=tolerance)
    with open_projector("offscreen") as projector:
        placement = projector.place(GRID)
        binary = (levels > 0.5).astype(np.uint8)
        projector.show(binary)  # a 0/1 grid is shown as before
        np.testing.assert_array_equal(projector.read_frame(), placement.upscale(binary))


def test_structured_patterns_alone_validate_but_draw_no_figure(tmp_path, capsys):
    camera = (5, 6)
    truth = np.random.default_rng(3).random((30, GRID[0] * GRID[1])).astype(np.float32)
    scan, transport = tmp_path / "known.h5", tmp_path / "t.npz"
    _known_scan(scan, truth, camera)
    _transport(truth * 1.1, camera).save(transport)
    assert main(["validate", str(transport), str(scan)]) == 0
    out = capsys.readouterr().out
    assert "held-out patterns" not in out and "3 structured patterns" in out
    assert "  b: relative error 10.00 %" in out and "flood: relative error 10.00 %" in out
    err = _refused(
        ["validate", str(transport), str(scan), "--figure", str(tmp_path / "f.png")], capsys
    )
    assert "--figure shows held-out random patterns" in err
