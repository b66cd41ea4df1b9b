"""Bit-plane frames: N halves packed into the bits of one 24-bit RGB video frame, in the DLPC350's
pattern order (G0..G7, R0..R7, B0..B7), rendered for real on EGL (and under Xvfb) and read back
to exactly the halves."""

import numpy as np
import pytest

from dualpix.display.bitplanes import (
    MAX_PLANES,
    PLANE_BITS,
    pack_planes,
    plane_names,
    unpack_planes,
)
from dualpix.display.projector import ProjectorSettings
from dualpix.display.spec import open_projector
from dualpix.errors import DualpixError
from dualpix.patterns import bernoulli_signs, halves


def _halves(count: int, grid: tuple[int, int], seed: int) -> np.ndarray:
    """``count`` halves of Bernoulli patterns, positive and negative in turn, as a scan has them."""
    rows = bernoulli_signs(seed, grid, (count + 1) // 2)
    frames = [half for row in rows for half in halves(row, grid)]
    return np.stack(frames[:count]).astype(np.uint8)


def test_the_bit_order_is_green_then_red_then_blue_least_significant_bit_first():
    assert plane_names()[:3] == ["G0", "G1", "G2"]
    assert plane_names()[7:9] == ["G7", "R0"] and plane_names()[16] == "B0"
    assert plane_names()[-1] == "B7" and len(PLANE_BITS) == MAX_PLANES == 24
    for plane, (channel, value) in {
        0: (1, 1),
        7: (1, 128),
        8: (0, 1),
        16: (2, 1),
        23: (2, 128),
    }.items():
        planes = np.zeros((24, 1, 1), np.uint8)
        planes[plane] = 1
        expected = np.zeros(3, np.uint8)
        expected[channel] = value
        np.testing.assert_array_equal(pack_planes(planes)[0, 0], expected)


@pytest.mark.parametrize("count", [1, 8, 23, 24])
def test_pack_and_unpack_are_inverse(count):
    planes = np.random.default_rng(count).integers(0, 2, (count, 5, 7), dtype=np.uint8)
    frame = pack_planes(planes)
    assert frame.shape == (5, 7, 3) and frame.dtype == np.uint8
    np.testing.assert_array_equal(unpack_planes(frame, count), planes)
    assert not unpack_planes(frame)[count:].any()  # the planes past N are dark
    np.testing.assert_array_equal(pack_planes(planes.astype(bool)), frame)


@pytest.mark.parametrize("count", [1, 8, 23, 24])
@pytest.mark.parametrize(
    ("spec", "grid", "region"),
    [
        ("offscreen:300x200", (16, 32), None),
        ("offscreen", (12, 10), None),
        ("offscreen:64x48", (4, 5), (3, 5, 29, 28)),
    ],
)
def test_rendered_packed_frames_unpack_to_exactly_the_halves(count, spec, grid, region):
    with open_projector(f"{spec}?bitplanes={count}") as projector:
        placement = projector.place(grid, region)
        for seed in (1, 2):
            planes = _halves(count, grid, seed + 10 * count)
            projector.show_planes(list(planes))
            frame = projector.read_packed_frame()
            assert frame.shape == (*placement.frame_shape, 3) and frame.dtype == np.uint8
            upscaled = np.stack([placement.upscale(plane) for plane in planes])
            np.testing.assert_array_equal(unpack_planes(frame, count), upscaled)
            np.testing.assert_array_equal(frame, pack_planes(upscaled))  # black outside
            np.testing.assert_array_equal(projector.read_planes(), upscaled)
            assert not unpack_planes(frame)[count:].any()
        assert projector.frames_shown == 2


def test_a_short_frame_leaves_its_last_planes_dark_and_blank_is_all_bits_off():
    with open_projector("offscreen:40x40?bitplanes=24&clock=60") as projector:
        assert projector.settings.clock == 60 and projector.bitplanes == 24
        placement = projector.place((4, 4))
        ones = np.ones((4, 4), np.uint8)
        projector.show_planes([ones] * 24)
        frame = projector.read_packed_frame()
        x, y, w, h = placement.region
        assert (frame[y : y + h, x : x + w] == 255).all() and frame.sum() == 255 * 3 * w * h
        projector.show_planes([ones, 1 - ones, ones])
        planes = projector.read_planes()
        assert planes[0].sum() == planes[2].sum() == w * h and not planes[1].any()
        assert not planes[3:].any()
        projector.blank()
        assert not projector.read_packed_frame().any()


def test_the_sync_patch_is_lit_in_every_plane_of_odd_frames():
    with open_projector("offscreen:64x32?bitplanes=8&sync=4") as projector:
        projector.place((4, 4), (16, 0, 48, 32))
        grids = list(_halves(8, (4, 4), 3))
        projector.show_planes(grids)
        assert projector.sync_on and (projector.read_packed_frame()[:4, :4] == 255).all()
        projector.show_planes(grids)
        assert not projector.sync_on and not projector.read_packed_frame()[:4, :4].any()


@pytest.mark.parametrize(
    ("query", "expected"),
    [
        ("bitplanes=24", {"bitplanes": 24}),
        ("bitplanes=24&clock=60", {"bitplanes": 24, "clock": 60.0}),
        ("clock=60&sync=8&bitplanes=1", {"bitplanes": 1, "clock": 60.0, "sync": 8}),
        ("bitplanes=12.0", {"bitplanes": 12}),
        ("", {"bitplanes": 0}),
    ],
)
def test_bitplanes_parse_and_combine_with_clock_and_sync(query, expected):
    settings = ProjectorSettings.from_query(query, f"window:1?{query}")
    for key, value in expected.items():
        assert getattr(settings, key) == value
    assert (settings.black, settings.white, settings.gamma, settings.channel) == (0, 1, 1, "white")


@pytest.mark.parametrize(
    ("spec", "expected"),
    [
        ("offscreen?bitplanes=0", "bitplanes=0 must be a whole number of planes 1..24"),
        ("offscreen?bitplanes=25", "bitplanes=25 must be a whole number of planes 1..24"),
        ("offscreen?bitplanes=-1", "bitplanes=-1 must be"),
        ("offscreen?bitplanes=2.5", "bitplanes=2.5 must be a whole number"),
        ("offscreen?bitplanes=many", "bitplanes='many' is not a number"),
        ("offscreen?bitplanes=", "bitplanes='' is not a number"),
        ("offscreen?bitplanes=8&gamma=2.2", "gamma does not apply to a bit-plane frame"),
        ("offscreen?black=0&bitplanes=8", "black does not apply"),
        ("offscreen?bitplanes=8&channel=g", "channel does not apply"),
        ("offscreen:64x64?white=0.5&bitplanes=24&black=0.1", "black, white do not apply"),
        ("offscreen?bitplane=8", "option 'bitplane' is unknown; use .*bitplanes"),
    ],
)
def test_bad_bitplane_specs_are_one_line_errors(spec, expected):
    with pytest.raises(DualpixError, match=expected) as error:
        open_projector(spec)
    assert "\n" not in str(error.value)


def test_settings_made_in_python_refuse_levels_with_bitplanes_too():
    with pytest.raises(DualpixError, match="gamma does not apply"):
        ProjectorSettings(gamma=2.2, bitplanes=24)
    with pytest.raises(DualpixError, match="must be a whole number"):
        ProjectorSettings(bitplanes=30)
    assert ProjectorSettings().bitplanes == 0


def test_packed_and_grey_frames_are_not_mixed_up():
    with open_projector("offscreen:32x32?bitplanes=4") as projector:
        projector.place((4, 4))
        with pytest.raises(DualpixError, match=r"shows packed frames \(show_planes\(\)\)"):
            projector.show(np.zeros((4, 4), np.uint8))
        with pytest.raises(DualpixError, match="read it with read_packed_frame"):
            projector.read_frame()
        with pytest.raises(DualpixError, match="5 bit planes for a bitplanes=4 projector"):
            projector.show_planes([np.zeros((4, 4), np.uint8)] * 5)
        with pytest.raises(DualpixError, match="0 bit planes"):
            projector.show_planes([])
        with pytest.raises(DualpixError, match=r"bit plane \(5, 4\) does not match"):
            projector.show_planes([np.zeros((5, 4), np.uint8)])
        with pytest.raises(DualpixError, match="only 0 and 1"):
            projector.show_planes([np.full((4, 4), 255, np.uint8)])
    with open_projector("offscreen:32x32") as projector:
        projector.place((4, 4))
        with pytest.raises(DualpixError, match="needs a bit-plane projector"):
            projector.show_planes([np.zeros((4, 4), np.uint8)])
        with pytest.raises(DualpixError, match="needs a bit-plane projector"):
            projector.read_packed_frame()
    with pytest.raises(DualpixError, match="a packed frame is"):
        unpack_planes(np.zeros((4, 4), np.float32))


@pytest.mark.parametrize("count", [8, 24])
def test_window_puts_the_packed_frame_on_screen_byte_for_byte(on_xvfb, count):
    with open_projector(f"window:0?bitplanes={count}&clock=60") as projector:
        assert projector.frame_shape == (240, 320)
        placement = projector.place((12, 16), (8, 4, 300, 230))
        assert placement.region == (14, 11, 288, 216)
        for seed in (1, 2):
            planes = _halves(count, (12, 16), seed)
            projector.show_planes(list(planes))
            frame = projector.read_packed_frame()
            upscaled = np.stack([placement.upscale(plane) for plane in planes])
            np.testing.assert_array_equal(unpack_planes(frame, count), upscaled)
            np.testing.assert_array_equal(frame, pack_planes(upscaled))
            window = np.rint(projector.read_window() * 255).astype(np.uint8)
            np.testing.assert_array_equal(window, frame)
