"""The simulated transport scene: T is linear, consistent both ways, sparse, and shows the text
to the projector (the dual image) but not to the camera, as in the paper's Fig. 3."""

import dataclasses
import time

import numpy as np
import pytest
from scipy import ndimage

from dualpix_sim.transport_scene import SCENES, TransportScene, make_scene


@pytest.fixture(scope="module")
def small():
    """Small enough that all of T can be made dense from rows()."""
    return make_scene(camera_shape=(48, 48), projector_shape=(32, 32))


@pytest.fixture(scope="module")
def default():
    return make_scene()


def centre_labels(scene):
    """Which surface each camera pixel's centre ray sees first (-1: nothing), as (H, W)."""
    rows, cols = scene.camera_shape
    y, x = np.mgrid[0:rows, 0:cols]
    xy = np.column_stack([x.ravel() + 0.5, y.ravel() + 0.5])
    return scene.camera.first_hits(scene.surfaces, xy)[0].reshape(rows, cols)


def test_render_is_linear_and_is_direct_plus_factored_interreflection(small):
    n = small.projector_shape[0] * small.projector_shape[1]
    rng = np.random.default_rng(1)
    a, b = rng.random(n), rng.random(n)
    combined = small.render(2 * a - 3 * b)
    np.testing.assert_allclose(combined, 2 * small.render(a) - 3 * small.render(b), atol=1e-9)
    p, f, q = small.interreflection[0]
    np.testing.assert_allclose(small.render(a), small.direct[0] @ a + p @ (f @ (q @ a)))
    batch = small.render(np.column_stack([a, b]))
    assert batch.shape == (48 * 48, 2) and batch.dtype == np.float64
    np.testing.assert_allclose(batch[:, 1], small.render(b))


def test_dual_and_render_agree_with_dense_rows(small):
    r = 48 * 48
    dense = small.rows(np.arange(r))
    assert dense.shape == (r, 32 * 32)
    np.testing.assert_allclose(small.dual(), dense.T @ np.ones(r), rtol=1e-5, atol=1e-9)
    light = np.random.default_rng(2).random(r)
    np.testing.assert_allclose(small.dual(light), dense.T @ light, rtol=1e-5, atol=1e-9)
    for cell in (0, 300, 517, 1023):
        unit = np.zeros(32 * 32)
        unit[cell] = 1
        np.testing.assert_allclose(small.render(unit), dense[:, cell], rtol=1e-5, atol=1e-12)


def test_background_rows_are_zero_and_surface_rows_are_not(default):
    labels = centre_labels(default)
    around = ndimage.minimum_filter(labels, size=3)
    background = np.flatnonzero((ndimage.maximum_filter(labels, size=3) == -1).ravel())
    card = np.flatnonzero((around == 1).ravel())
    assert len(background) > 0.2 * labels.size and len(card) > 500
    lit = default.lit_pixels()
    assert not np.isin(background, lit).any()
    assert np.isin(card, lit).all()
    sample = np.concatenate([background[::97], card[::23]])
    nonzero = (default.rows(sample) != 0).any(axis=1)
    np.testing.assert_array_equal(nonzero, np.isin(sample, lit))
    # a table pixel outside the projector's frame still gets the card's glow
    assert default.direct[0].getnnz(axis=1)[lit].min() == 0


def test_rows_are_sparse_and_nonnegative(default):
    nnz = default.direct[0].getnnz(axis=1)
    # measured 70 at 128/128 and 83 at 256/256 (default blur 1 cell, kernel cut at 2.5 sigma);
    # a 128 camera on a 256 grid sees twice the cells per pixel: 127
    assert nnz.max() <= 100
    assert default.direct[0].dtype == np.float32 and default.direct[0].data.min() > 0
    p, f, q = default.interreflection[0]
    assert p.data.min() > 0 and q.data.min() > 0 and f.min() >= 0
    sharper = make_scene(blur=0.5, interreflection=None)
    assert sharper.direct[0].getnnz(axis=1).max() < nnz.max()


def test_interreflection_off_leaves_only_the_direct_term(default):
    for off in (0, None):
        scene = make_scene(interreflection=off)
        assert scene.interreflection is None
        assert (scene.direct[0] != default.direct[0]).nnz == 0
        pixels = default.lit_pixels()[::500]
        np.testing.assert_array_equal(scene.rows(pixels), scene.direct[0][pixels].toarray())


def test_interreflection_is_a_low_nonlocal_tail_of_the_card_rows(default):
    labels = centre_labels(default).ravel()
    card = np.flatnonzero(labels == 1)
    n = default.projector_shape[0] * default.projector_shape[1]
    direct = default.direct[0] @ np.ones(n)
    fraction = (default.render(np.ones(n))[card] - direct[card]) / direct[card]
    # measured: mean 7.7 %, 5th-95th percentile 4.8-10.2 % at the default strength (1: 5.1 %)
    assert 0.05 < fraction.mean() < 0.15
    pixel = card[len(card) // 2]
    row = default.rows([pixel])[0]
    footprint = np.zeros(n, dtype=bool)
    footprint[default.direct[0][pixel].indices] = True
    far = ~ndimage.binary_dilation(footprint.reshape(default.projector_shape), iterations=10)
    far = far.ravel()
    # measured: 6828 nonzeros more than 10 cells away, the largest 0.07 % of the direct peak
    assert np.count_nonzero(row[far]) > 1000
    assert row[far].max() < 0.01 * row[footprint].max()


def test_text_is_readable_in_the_dual_image_but_not_from_the_camera(default):
    h, w = default.projector_shape
    view = default.projector_view()
    inside = ndimage.binary_erosion((view.surface == 1).reshape(h, w), np.ones((5, 5)))
    truth = view.albedo.reshape(h, w)
    dual = default.dual().reshape(h, w)
    flood = default.render(np.ones(h * w)).reshape(default.camera_shape)
    xy = view.camera_xy[inside.ravel()] - 0.5
    seen = np.zeros((h, w))
    seen[inside] = ndimage.map_coordinates(flood, [xy[:, 1], xy[:, 0]], order=1)

    def detail(image):
        """Detail along the text lines, where a camera pixel spans 6-7 cells of the card."""
        return (image - ndimage.gaussian_filter1d(image, 2.0, axis=1))[inside]

    # Whole images would correlate for the wrong reasons: the camera view keeps the layout of
    # the lines (0.77 with the truth), and the dual is lit by the camera from one side (0.66).
    # Along the lines, measured at 128/128, seed 0: dual 0.87, camera 0.14 (seeds 1, 2: 0.90
    # and 0.10, 0.90 and 0.16; at 256/256: 0.91 and 0.25; at 64/64: 0.81 and 0.18).
    assert np.corrcoef(detail(dual), detail(truth))[0, 1] > 0.8
    assert np.corrcoef(detail(seen), detail(truth))[0, 1] < 0.3


def test_smallest_sizes(capsys):
    started = time.perf_counter()
    scene = make_scene(camera_shape=(64, 64), projector_shape=(32, 32))
    seconds = time.perf_counter() - started
    assert scene.camera_shape == (64, 64) and scene.projector_shape == (32, 32)
    p, f, q = scene.interreflection[0]
    assert scene.direct[0].shape == (4096, 1024)
    assert p.shape == (4096, f.shape[0]) and q.shape == (f.shape[1], 1024)
    assert scene.render(np.ones(1024)).shape == (4096,) and scene.dual().shape == (1024,)
    assert len(scene.lit_pixels()) > 1000
    with capsys.disabled():
        print(f"\n64x64 camera, 32x32 grid: built in {seconds:.2f} s")


def test_fig2_size_builds_in_seconds(capsys):
    started = time.perf_counter()
    scene = make_scene(camera_shape=(256, 256), projector_shape=(256, 256))
    seconds = time.perf_counter() - started
    nnz = scene.direct[0].getnnz(axis=1)
    assert scene.direct[0].shape == (65536, 65536) and nnz.max() <= 100
    with capsys.disabled():
        print(f"\n256x256 camera, 256x256 grid: built in {seconds:.2f} s, max nnz/row {nnz.max()}")


def test_colour_gives_one_transport_per_channel():
    grey = make_scene(camera_shape=(64, 64), projector_shape=(32, 32))
    colour = make_scene(camera_shape=(64, 64), projector_shape=(32, 32), colour=True)
    assert grey.channels == 1 and colour.channels == 3
    assert len(colour.direct) == 3 and len(colour.interreflection) == 3
    red, blue = colour.dual(channel=0), colour.dual(channel=2)
    assert red.shape == blue.shape == (1024,) and not np.allclose(red, blue)
    # same geometry and no black albedo: every channel has the grey transport's sparsity
    for channel in colour.direct:
        np.testing.assert_array_equal(channel.indptr, grey.direct[0].indptr)
        np.testing.assert_array_equal(channel.indices, grey.direct[0].indices)


def test_deterministic_and_seeded():
    one = make_scene(camera_shape=(64, 64), projector_shape=(32, 32), seed=3)
    two = make_scene(camera_shape=(64, 64), projector_shape=(32, 32), seed=3)
    other = make_scene(camera_shape=(64, 64), projector_shape=(32, 32), seed=4)
    assert (one.direct[0] != two.direct[0]).nnz == 0
    np.testing.assert_array_equal(one.dual(), two.dual())
    assert not np.allclose(one.dual(), other.dual())


def test_table_scene_and_errors():
    assert SCENES[0] == "card"
    table = make_scene("table", camera_shape=(64, 64), projector_shape=(32, 32))
    assert len(table.surfaces) == 1 and table.interreflection is None
    assert len(table.lit_pixels()) > 500
    with pytest.raises(ValueError, match="unknown"):
        make_scene("cube")
    with pytest.raises(ValueError, match="shape"):
        table.render(np.ones(5))


# Global light: the corner (every diffuse bounce) and subsurface scattering, for any scene.

CORNER = dict(camera_shape=(40, 40), projector_shape=(24, 24))
SCATTERED = dict(subsurface=0.3, subsurface_sigma=1.5)


@pytest.fixture(scope="module")
def corner():
    return make_scene("corner", **CORNER)


def dense_transport(scene):
    """All of T, column by column, through render alone (small scenes only)."""
    n = scene.projector_shape[0] * scene.projector_shape[1]
    return scene.render(np.eye(n))


@pytest.mark.parametrize(
    ("name", "options"),
    [("corner", {}), ("corner", SCATTERED), ("card", SCATTERED)],
)
def test_render_dual_and_rows_are_one_matrix(name, options):
    scene = make_scene(name, **CORNER, **options)
    n = 24 * 24
    rng = np.random.default_rng(7)
    light, camera = rng.random((n, 3)), rng.random(40 * 40)
    # the dot test: <T l, c> = <l, Tᵀ c>
    np.testing.assert_allclose(camera @ scene.render(light), scene.dual(camera) @ light, rtol=1e-9)
    dense = dense_transport(scene)
    pixels = rng.choice(scene.lit_pixels(), 5, replace=False)
    np.testing.assert_allclose(scene.rows(pixels), dense[pixels], rtol=1e-6, atol=1e-12)
    np.testing.assert_allclose(scene.dual(camera), dense.T @ camera, rtol=1e-6, atol=1e-12)
    assert dense.min() >= 0
    lit = (dense > 0).any(axis=1)
    np.testing.assert_array_equal(np.flatnonzero(lit), scene.lit_pixels())


def test_corner_interreflection_carries_a_fifth_to_two_fifths_of_the_light():
    scene = make_scene("corner", camera_shape=(64, 64), projector_shape=(64, 64))
    share = scene.global_share()
    lit = np.isfinite(share)
    assert np.array_equal(np.flatnonzero(lit), scene.lit_pixels())
    share = share[lit]
    # measured at 64/64, seeds 0-2: median 22.9 %, quartiles 14.5-33.9 %, 42 % of the lit
    # pixels between 20 and 40 % (128/128: 22.7 %, 14.1-33.6 %, 43 %); docs/simulator.md
    assert 0.18 < np.median(share) < 0.3
    assert np.mean((share >= 0.2) & (share <= 0.4)) > 0.35
    assert share.min() > 0.02 and share.max() < 0.8


def test_every_bounce_adds_to_one_bounce_and_off_leaves_the_direct_light(corner):
    p, m, q = corner.interreflection[0]
    assert m.shape == (p.shape[1], q.shape[0]) and m.dtype == np.float32
    once = TransportScene(
        corner.camera, corner.projector, corner.surfaces, 1.0, 1.0, corner.reference
    )
    _, f, _ = once.interreflection[0]
    # more bounces only add light, and the first of them is the single bounce
    assert (m >= f).all() and m.sum() > 1.1 * f.sum()
    assert np.nanmedian(corner.global_share()) > np.nanmedian(once.global_share())
    off = make_scene("corner", **CORNER, interreflection=0)
    assert off.interreflection is None and (off.direct[0] != corner.direct[0]).nnz == 0
    assert np.nanmax(off.global_share()) == 0
    with pytest.raises(ValueError, match="too strong"):
        make_scene("corner", **CORNER, interreflection=3)


def test_corner_is_deterministic_in_its_seed_and_has_colour(corner):
    again = make_scene("corner", **CORNER, **SCATTERED)
    twice = make_scene("corner", **CORNER, **SCATTERED)
    other = make_scene("corner", **CORNER, **SCATTERED, seed=1)
    np.testing.assert_array_equal(again.interreflection[0][1], twice.interreflection[0][1])
    assert (again.subsurface != twice.subsurface).nnz == 0
    np.testing.assert_array_equal(again.dual(), twice.dual())
    assert not np.allclose(again.dual(), other.dual())
    colour = make_scene("corner", **CORNER, colour=True)
    assert colour.channels == 3 and len(colour.interreflection) == 3
    assert not np.allclose(colour.dual(channel=0), colour.dual(channel=2))
    # the posters are seen by the projector: its dual image has their structure
    view = corner.projector_view()
    assert set(np.unique(view.surface)) == {-1, 0, 1, 2}
    assert np.corrcoef(corner.dual()[view.surface == 0], view.albedo[view.surface == 0])[0, 1] > 0.5


def test_subsurface_moves_light_a_few_cells_on_its_own_surface():
    plain = make_scene("card", **CORNER, interreflection=0)
    scattered = make_scene("card", **CORNER, interreflection=0, **SCATTERED)
    h, w = scattered.projector_shape
    view = scattered.projector_view()
    lit = view.surface >= 0
    columns = np.asarray(scattered.subsurface.sum(axis=0)).ravel()
    np.testing.assert_allclose(columns[lit], 1, rtol=1e-5)  # no light made or lost
    pixel = np.argmax(plain.direct[0].getnnz(axis=1))
    before, after = plain.rows([pixel])[0], scattered.rows([pixel])[0]
    footprint = (before > 0).reshape(h, w)
    reach = ndimage.binary_dilation(footprint, np.ones((3, 3)), iterations=3)  # 2.5 sigma
    spread = (after > 0).reshape(h, w)
    assert spread.sum() > footprint.sum() and not (spread & ~reach).any()
    assert (view.surface[spread.ravel()] == view.surface[footprint.ravel()][0]).all()
    # under flood the moved light mostly returns: the flood image barely changes
    n = h * w
    assert np.nanmedian(scattered.global_share()) == pytest.approx(0.3, abs=0.02)
    flood, moved = plain.render(np.ones(n)), scattered.render(np.ones(n))
    assert np.median(np.abs(moved - flood)[flood > 0] / flood[flood > 0]) < 0.05
    for bad in ({"subsurface": 1.5}, {"subsurface": 0.2, "subsurface_sigma": 0}):
        with pytest.raises(ValueError, match="subsurface"):
            make_scene("card", **CORNER, **bad)


def test_card_transport_is_unchanged():
    """Figures from the code before the corner and subsurface were added (seed 0)."""
    scene = make_scene(camera_shape=(48, 48), projector_shape=(32, 32), subsurface=0)
    direct = scene.direct[0]
    data = direct.data.astype(np.float64)
    assert scene.subsurface is None and direct.nnz == 17358
    np.testing.assert_allclose(data.sum(), 220.76978826840786, rtol=1e-6)
    np.testing.assert_allclose((data * (direct.indices % 7)).sum(), 663.4821851695233, rtol=1e-6)
    np.testing.assert_allclose(scene.render(np.ones(1024)).sum(), 262.3889438684223, rtol=1e-6)
    np.testing.assert_allclose(scene.dual() @ np.arange(1024), 146678.0525312795, rtol=1e-6)
    f = scene.interreflection[0][1].astype(np.float64)
    np.testing.assert_allclose(f.sum(), 61.25354136462829, rtol=1e-6)


def test_camera_url_opens_the_corner_with_subsurface(tmp_path):
    h5py = pytest.importorskip("h5py")
    from dualpix.acquisition.scan import ScanPlan, scan_transport
    from dualpix.errors import DualpixError

    url = "camera://sim?scene=corner&camera=12x10&subsurface=0.3&subsurface_sigma=1.5&seed=2"
    out = tmp_path / "corner.h5"
    scan_transport(ScanPlan((8, 8), 2, seed=1), url, "offscreen", out, progress=False)
    with h5py.File(out) as handle:
        dual = handle["ground_truth/dual"][()]
    scene = make_scene("corner", camera_shape=(10, 12), projector_shape=(8, 8), seed=2, **SCATTERED)
    np.testing.assert_allclose(dual.ravel(), scene.dual(), rtol=1e-6)
    with pytest.raises(DualpixError, match="subsurface") as caught:
        bad = "camera://sim?scene=corner&camera=12x10&subsurface=0.3&subsurface_sigma=9"
        scan_transport(ScanPlan((8, 8), 2, seed=1), bad, "offscreen", tmp_path / "x.h5", False)
    assert "\n" not in str(caught.value)


def test_every_bounce_solves_the_bounce_equation(corner):
    """With one albedo everywhere D = ρ I, so M must satisfy M = F + ρ F M exactly."""
    grey = tuple(
        dataclasses.replace(surface, albedo=np.full((2, 2, 1), 0.6, np.float32))
        for surface in corner.surfaces
    )
    views = (corner.camera, corner.projector, grey, 1.0, 1.0, corner.reference)
    f = TransportScene(*views).interreflection[0][1].astype(np.float64)
    m = TransportScene(*views, every_bounce=True).interreflection[0][1].astype(np.float64)
    np.testing.assert_allclose(m, f + 0.6 * f @ m, rtol=1e-4, atol=1e-7 * m.max())
    # the series' terms: two bounces and more are what one bounce misses
    np.testing.assert_allclose(m - f, 0.6 * f @ f + 0.36 * f @ f @ m, rtol=1e-3, atol=1e-7)
