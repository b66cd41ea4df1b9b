"""The global part of a transport: smooth light from many cells beside each pixel's sparse row.

The transports here are made by this file's own generators, not the simulator's: direct
footprints of a few cells, plus light from everywhere (a few smooth fields mixed differently
at every pixel: low rank across pixels) or light spread a few cells around each footprint
(smooth, but different at every pixel).
"""

import zipfile

import numpy as np
import pytest
import scipy.sparse

from dualpix.errors import DualpixError
from dualpix.patterns import bernoulli_signs
from dualpix.reconstruction.noise import differential_noise
from dualpix.reconstruction.transport.atoms import DenseAtoms
from dualpix.reconstruction.transport.block_solver import RESIDUAL_FLOOR, solve_block
from dualpix.reconstruction.transport.global_light import (
    global_model,
    node_count,
    shared_weights,
    shrunk_singular_values,
    tents,
)
from dualpix.reconstruction.transport.light_transport import LightTransport, load_transport
from dualpix.reconstruction.transport.reconstruct import TransportSettings, reconstruct_transport

GRID = (32, 32)
CELLS = GRID[0] * GRID[1]
PATTERNS = 400


@pytest.fixture(scope="module")
def signs():
    return bernoulli_signs(21, GRID, PATTERNS).astype(np.float32)


def _direct(pixels: int, seed: int) -> np.ndarray:
    """Compact footprints: a 3 x 2 to 5 x 4 block of cells per pixel with uneven values."""
    rng = np.random.default_rng(seed)
    rows = np.zeros((pixels, *GRID))
    for row in rows:
        y, x = rng.integers(2, GRID[0] - 6, 2)
        h, w = rng.integers(3, 6), rng.integers(2, 5)
        row[y : y + h, x : x + w] = rng.uniform(0.3, 1.0, (h, w)) / (h * w)
    return rows.reshape(pixels, -1)


def _from_everywhere(direct: np.ndarray, share: float, seed: int) -> np.ndarray:
    """Each pixel gets ``share`` of its light from a mix of four smooth fields."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[: GRID[0], : GRID[1]] / GRID[0]
    fields = np.stack(
        [
            np.exp(-((xx - cx) ** 2 + (yy - cy) ** 2) / (2 * s * s)).ravel()
            for cx, cy, s in rng.uniform([0, 0, 0.2], [1, 1, 0.6], (4, 3))
        ]
    )
    mixed = rng.uniform(0, 1, (len(direct), 4)) @ fields
    mixed *= (share / (1 - share) * direct.sum(axis=1) / mixed.sum(axis=1))[:, None]
    return direct + mixed


def _spread(direct: np.ndarray, share: float, sigma: float) -> np.ndarray:
    """``share`` of each pixel's light blurred by a Gaussian of ``sigma`` cells."""
    radius = int(np.ceil(3 * sigma))
    offsets = np.arange(-radius, radius + 1)
    kernel = np.exp(-(offsets[:, None] ** 2 + offsets[None, :] ** 2) / (2 * sigma**2))
    blurred = np.zeros((len(direct), *GRID))
    images = direct.reshape(len(direct), *GRID)
    padded = np.pad(images, ((0, 0), (radius, radius), (radius, radius)))
    for i, dy in enumerate(offsets):
        for j, dx in enumerate(offsets):
            window = padded[
                :, radius + dy : radius + dy + GRID[0], radius + dx : radius + dx + GRID[1]
            ]
            blurred += kernel[i, j] * window
    blurred = blurred.reshape(len(direct), -1)
    blurred *= (direct.sum(axis=1) / blurred.sum(axis=1))[:, None]
    return (1 - share) * direct + share * blurred


def _scan(signs: np.ndarray, truth: np.ndarray, noise: float, seed: int = 0):
    """Both halves of every pattern through ``truth``, with Gaussian noise of ``noise`` x the
    brightest half-lit pixel: the measurements, their noise levels and flood-lit values."""
    lit = (signs > 0).astype(np.float64)
    up, down = lit @ truth.T, (1.0 - lit) @ truth.T
    if noise:
        rng = np.random.default_rng(seed)
        sigma = noise * (truth.sum(axis=1) / 2).max()
        up, down = up + rng.normal(0, sigma, up.shape), down + rng.normal(0, sigma, down.shape)
    flood = up.mean(axis=0) + down.mean(axis=0)
    return (up - down).astype(np.float32), differential_noise(up, down), flood


def _dense(result) -> np.ndarray:
    dense = result.coefficients.toarray().astype(np.float64)
    if result.global_weights is not None:
        dense += result.global_weights.astype(np.float64) @ result.global_functions
    return dense


def _relight_errors(estimate: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    """Relative error relighting 32 random halves, and four structured patterns together."""
    rng = np.random.default_rng(99)
    random = (rng.random((CELLS, 32)) < 0.5).astype(np.float64)
    yy, xx = np.mgrid[: GRID[0], : GRID[1]]
    structured = np.stack(
        [
            (xx < GRID[1] // 2).ravel(),
            (yy < GRID[0] // 3).ravel(),
            ((xx // 8 + yy // 8) % 2 == 0).ravel(),
            ((xx - 10) ** 2 + (yy - 20) ** 2 < 16).ravel(),
        ],
        axis=1,
    ).astype(np.float64)
    return tuple(
        float(np.linalg.norm((estimate - truth) @ light) / np.linalg.norm(truth @ light))
        for light in (random, structured)
    )


def test_tents_are_a_partition_of_unity_and_fewer_for_short_scans():
    functions = tents((20, 13), (5, 4))
    assert functions.shape == (20, 260) and functions.dtype == np.float32
    np.testing.assert_allclose(functions.sum(axis=0), 1.0, atol=1e-6)
    assert functions.min() >= 0
    assert node_count(256, 1000) == 14 and node_count(256, 2000) == 14
    assert node_count(256, 100) == 4 and node_count(3, 1000) == 3 and node_count(64, 3) == 1


@pytest.mark.parametrize(
    ("generator", "limits"),
    [
        ("everywhere", (0.003, 0.003)),  # measured 0.01 %, 0.01 %
        ("spread", (0.006, 0.008)),  # measured 0.18 %, 0.24 %
    ],
)
def test_global_light_relights_to_a_percent_where_sparse_rows_cannot(signs, generator, limits):
    direct = _direct(60, seed=1)
    truth = (
        _from_everywhere(direct, 0.3, 2) if generator == "everywhere" else _spread(direct, 0.3, 2.0)
    )
    y, noise, flood = _scan(signs, truth, 0.0)
    default = reconstruct_transport(signs, y, noise, GRID, flood=flood)
    sparse = reconstruct_transport(
        signs, y, noise, GRID, TransportSettings(global_light=False), flood=flood
    )
    with_global = _relight_errors(_dense(default), truth)
    without = _relight_errors(_dense(sparse), truth)
    assert with_global[0] < limits[0] and with_global[1] < limits[1]
    assert min(without) > 3 * max(with_global)


def test_with_camera_noise_global_light_stays_within_target(signs):
    direct = _direct(60, seed=3)
    truth = _from_everywhere(direct, 0.3, 4)
    y, noise, flood = _scan(signs, truth, 0.01)
    result = reconstruct_transport(signs, y, noise, GRID, flood=flood)
    random, structured = _relight_errors(_dense(result), truth)
    assert random < 0.006 and structured < 0.02  # measured 0.27 %, 0.99 %


def _from_a_nearby_wall(direct: np.ndarray, camera: tuple[int, int], share: float) -> np.ndarray:
    """Each pixel gets ``share`` of its light from a bright spot of the pattern grid that moves
    with the pixel's place in the camera image, times a texture: smooth across the image, but
    of high rank over the whole of it (no few fields mix to it)."""
    rng = np.random.default_rng(11)
    yy, xx = np.mgrid[: GRID[0], : GRID[1]] / GRID[0]
    py, px = np.divmod(np.arange(len(direct)), camera[1])
    cy, cx = (0.1 + 0.8 * py / camera[0])[:, None], (0.1 + 0.8 * px / camera[1])[:, None]
    fields = np.exp(-((xx.ravel() - cx) ** 2 + (yy.ravel() - cy) ** 2) / (2 * 0.15**2))
    fields *= rng.uniform(0.5, 1.0, (len(direct), 1))
    fields *= (share / (1 - share) * direct.sum(axis=1) / fields.sum(axis=1))[:, None]
    return direct + fields


def test_neighbouring_pixels_share_their_global_light_where_the_whole_image_cannot(signs):
    """Global light that changes across the image is of low rank only over a patch of it:
    shared among neighbours (the camera's layout given), noisy half planes and spots relight
    far closer to the truth than shared over all pixels as one group."""
    camera = (24, 24)
    truth = _from_a_nearby_wall(_direct(camera[0] * camera[1], seed=12), camera, 0.3)
    y, noise, flood = _scan(signs, truth, 0.01, seed=13)
    one_group = reconstruct_transport(signs, y, noise, GRID, flood=flood)
    neighbours = reconstruct_transport(signs, y, noise, GRID, flood=flood, camera_shape=camera)
    assert (neighbours.coefficients != one_group.coefficients).nnz == 0
    _, structured_one = _relight_errors(_dense(one_group), truth)
    _, structured = _relight_errors(_dense(neighbours), truth)
    assert structured < 0.8 * structured_one  # measured 1.31 % and 0.86 %
    for wrong in ((24, 25), (-24, -24), (576,)):
        with pytest.raises(DualpixError, match="camera shape"):
            reconstruct_transport(signs, y, noise, GRID, flood=flood, camera_shape=wrong)


def test_direct_only_rows_keep_their_sparse_result_exactly(signs):
    truth = _direct(40, seed=5)
    y, noise, flood = _scan(signs, truth, 0.0)
    default = reconstruct_transport(signs, y, noise, GRID, flood=flood)
    sparse = reconstruct_transport(
        signs, y, noise, GRID, TransportSettings(global_light=False), flood=flood
    )
    assert (default.coefficients != sparse.coefficients).nnz == 0
    assert not np.any(default.global_weights)


class _CountedAtoms(DenseAtoms):
    """Aᵀ that counts the rows it screens: one per pixel at first, one per re-screening."""

    screened = 0

    def correlate(self, y):
        self.screened += len(y)
        return super().correlate(y)


def _rescreened(signs, truth, grid, flood_given: bool):
    """A noise-free block's pursuit (with the flood-lit values, as before a global part, or
    without) and how many of its rows were re-screened."""
    y, _, flood = _scan(signs, truth, 0.0)
    atoms = _CountedAtoms(np.ascontiguousarray(signs.T))
    rows = y.T.copy()
    tol = np.full(len(rows), RESIDUAL_FLOOR)
    given = {"flood": flood, "totals": np.ones(truth.shape[1], np.float32)} if flood_given else {}
    solution = solve_block(atoms, rows, tol, grid, TransportSettings().rule, 300, 0.1, **given)
    return solution, atoms.screened - len(rows)


def test_pixels_lacking_only_global_light_are_left_to_the_tents(signs):
    """A pixel whose pursuit explains its ±1 rows but not its flood-lit value lacks light the
    patterns barely see: with a global part to follow it is not re-screened. Pixels whose
    sparse rows predict their flood-lit value (weak cells hidden beside strong ones) are
    re-screened as before, with the same result."""
    hidden = _direct(24, seed=14)
    rng = np.random.default_rng(16)
    for row in hidden:
        row[rng.choice(CELLS, 6, replace=False)] += 0.005 * row.sum()
    alone, rescreened_alone = _rescreened(signs, hidden, GRID, flood_given=False)
    beside, rescreened_beside = _rescreened(signs, hidden, GRID, flood_given=True)
    assert rescreened_beside == rescreened_alone > 0
    assert all(np.array_equal(getattr(alone, f), getattr(beside, f)) for f in ("cells", "values"))
    # on a finer grid the ±1 rows see 20 % of smooth light too weakly to leave 1 % unexplained
    grid = (64, 64)
    direct = np.zeros((24, grid[0] * grid[1]))
    for row in direct:
        row[rng.choice(len(row), 2, replace=False)] = rng.uniform(0.5, 1.0, 2)
    yy, xx = np.mgrid[: grid[0], : grid[1]] / grid[0]
    field = np.exp(-((xx - 0.4) ** 2 + (yy - 0.6) ** 2) / 0.5).ravel()
    truth = direct + np.outer(direct.sum(axis=1) / 4, field / field.sum())
    fine = bernoulli_signs(22, grid, PATTERNS).astype(np.float32)
    _, rescreened_alone = _rescreened(fine, truth, grid, flood_given=False)
    _, rescreened_beside = _rescreened(fine, truth, grid, flood_given=True)
    assert rescreened_alone == 24 and rescreened_beside == 0


def test_processes_give_the_same_global_part_as_one_process(signs):
    truth = _from_everywhere(_direct(24, seed=6), 0.3, 7)
    y, noise, flood = _scan(signs, truth, 0.01)
    runs = [
        reconstruct_transport(
            signs,
            y,
            noise,
            GRID,
            TransportSettings(block=8, workers=workers),
            flood=flood,
            camera_shape=(1, 24),  # tiles of 16 and 8 + 16 pixels
        )
        for workers in (None, 2)
    ]
    assert (runs[0].coefficients != runs[1].coefficients).nnz == 0
    np.testing.assert_array_equal(runs[0].global_weights, runs[1].global_weights)
    assert np.any(runs[0].global_weights)


def _transport_with_global(rows: int = 6) -> LightTransport:
    rng = np.random.default_rng(8)
    matrix = scipy.sparse.random(rows, 48, density=0.1, random_state=2, format="csr")
    functions = tents((6, 8), (2, 3))
    weights = rng.random((rows, len(functions))).astype(np.float32)
    return LightTransport(
        matrix.astype(np.float32),
        (2, 3),
        (6, 8),
        global_functions=functions,
        global_weights=weights,
    )


def test_relight_and_dual_use_the_global_part_and_the_file_round_trips(tmp_path):
    transport = _transport_with_global()
    dense = transport.matrix.toarray() + transport.global_weights @ transport.global_functions
    light, camera = np.random.default_rng(1).random((2, 48))[0], np.arange(6.0)
    np.testing.assert_allclose(transport.relight(light).ravel(), dense @ light, rtol=1e-6)
    np.testing.assert_allclose(transport.dual(camera).ravel(), dense.T @ camera, rtol=1e-6)
    path = tmp_path / "T.npz"
    transport.save(path)
    sparse_part = scipy.sparse.load_npz(path)
    np.testing.assert_array_equal(sparse_part.toarray(), transport.matrix.toarray())
    again = load_transport(path)
    np.testing.assert_array_equal(again.global_weights, transport.global_weights)
    np.testing.assert_array_equal(again.relight(light), transport.relight(light))


def _rewritten(source, target, **changes) -> None:
    """``source``'s npz with some arrays replaced (None: removed)."""
    with np.load(source) as arrays:
        contents = {key: arrays[key] for key in arrays.files}
    for key, value in changes.items():
        if value is None:
            contents.pop(key)
        else:
            contents[key] = value
    with open(target, "wb") as handle:
        np.savez(handle, **contents)


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"global_weights": None}, "not its partner"),
        ({"global_weights": np.zeros((5, 6), np.float32)}, r"global_weights has shape \[5, 6\]"),
        ({"global_functions": np.zeros((6, 40), np.float32)}, "functions of the 48 projector"),
        ({"global_weights": np.full((6, 6), np.nan, np.float32)}, "NaN or infinite"),
        ({"global_functions": np.zeros(48, np.float32)}, "expected 2 dimension"),
    ],
)
def test_a_damaged_global_part_is_a_one_line_error(tmp_path, changes, message):
    good = tmp_path / "T.npz"
    _transport_with_global().save(good)
    bad = tmp_path / "bad.npz"
    _rewritten(good, bad, **changes)
    with pytest.raises(DualpixError, match=message) as caught:
        load_transport(bad)
    assert "\n" not in str(caught.value)
    assert zipfile.is_zipfile(bad)


def test_shared_weights_keep_what_many_pixels_see_and_drop_each_pixels_noise(signs):
    """Rank-3 weights plus noise of their own estimate's covariance σ² (SᵀS)⁻¹: sharing brings
    them several times closer to the truth; with no noise they are left exactly as they are."""
    seen = global_model(signs, GRID, None).seen
    rng = np.random.default_rng(3)
    truth = rng.random((500, 3)) @ rng.random((3, seen.shape[1]))
    covariance = np.linalg.inv(seen.T @ seen)
    sigma = np.full(500, 0.05)
    noisy = truth + rng.multivariate_normal(np.zeros(seen.shape[1]), covariance, 500) * 0.05
    shared = shared_weights(noisy.astype(np.float32), sigma, seen)
    assert np.linalg.norm(shared - truth) < 0.3 * np.linalg.norm(noisy - truth)
    same = shared_weights(truth.astype(np.float32), np.zeros(500), seen)
    np.testing.assert_array_equal(same, truth.astype(np.float32))


def test_shared_weights_shrink_what_noise_adds_closer_than_truncating_at_the_true_rank(signs):
    """Weights of rank 8, from strong to near the noise's edge, plus the noise of their own
    estimate: shrinking each kept singular value beats keeping the true rank's components whole
    (Gavish and Donoho's guarantee; a hard threshold, at best, is that truncation)."""
    seen = global_model(signs, GRID, None).seen
    rows, m = 500, seen.shape[1]
    values, vectors = np.linalg.eigh(seen.T @ seen)
    root, inverse_root = ((vectors * np.sqrt(values) ** p) @ vectors.T for p in (1, -1))
    rng = np.random.default_rng(3)
    left = np.linalg.qr(rng.normal(size=(rows, 8)))[0]
    right = np.linalg.qr(rng.normal(size=(m, 8)))[0]
    strengths = (np.sqrt(rows) + np.sqrt(m)) * np.geomspace(4.0, 1.3, 8)
    sigma = np.full(rows, 0.05)
    truth = (left * strengths) @ right.T @ inverse_root * sigma[:, None]
    noisy = truth + rng.normal(size=(rows, m)) @ inverse_root * sigma[:, None]
    u, s, vt = np.linalg.svd(noisy / sigma[:, None] @ root, full_matrices=False)
    truncated = (u[:, :8] * s[:8]) @ vt[:8] @ inverse_root * sigma[:, None]
    shared = shared_weights(noisy.astype(np.float32), sigma, seen)
    # measured 0.344 against 0.366 of the noise's norm
    assert np.linalg.norm(shared - truth) < 0.95 * np.linalg.norm(truncated - truth)


def test_shrunk_singular_values_follow_the_square_case_and_drop_the_noise_bulk():
    """For a square n x n matrix the optimal shrinker is sqrt(y² − 4n) (noise 1 per entry), and
    nothing at or below the bulk edge 2√n survives."""
    n = 400
    singular = np.array([100.0, 60.0, 41.0, 40.0, 10.0])
    expected = np.sqrt(np.maximum(singular**2 - 4 * n, 0.0))
    np.testing.assert_allclose(shrunk_singular_values(singular, (n, n)), expected, rtol=1e-12)
    tall = shrunk_singular_values(np.array([1e6, 30.0]), (900, 25))  # edge 30 + 5
    assert tall[0] == pytest.approx(1e6, rel=1e-8) and tall[1] == 0.0
