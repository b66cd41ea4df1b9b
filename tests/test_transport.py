"""Full-transport reconstruction, light transport files, relighting, duals and validation."""

import numpy as np
import pytest
import scipy.sparse
from transport_scans import known_transport_scan

from dualpix.errors import DualpixError
from dualpix.io.acquisition_file import read_acquisition
from dualpix.patterns import bernoulli_signs
from dualpix.reconstruction.noise import differential_noise
from dualpix.reconstruction.operators import make_basis
from dualpix.reconstruction.transport.light_transport import (
    MIXED,
    LightTransport,
    load_transport,
    load_transports,
    save_transports,
)
from dualpix.reconstruction.transport.reconstruct import (
    TransportSettings,
    reconstruct_transport,
    transport_from_scan,
)
from dualpix.reconstruction.transport.validation import validate

GRID = (64, 64)


def _sparse_rows(rows: int, cells: int, max_nonzeros: int, seed: int) -> np.ndarray:
    """Rows with 1..max_nonzeros positive entries spanning a 10:1 range; a few all-zero rows."""
    rng = np.random.default_rng(seed)
    matrix = np.zeros((rows, cells))
    for i in range(rows):
        count = rng.integers(1, max_nonzeros + 1)
        matrix[i, rng.choice(cells, count, replace=False)] = rng.uniform(0.1, 1.0, count)
    matrix[::17] = 0.0
    return matrix


@pytest.fixture(scope="module")
def patterns():
    return bernoulli_signs(11, GRID, 1000).astype(np.float32)


def test_exactly_sparse_rows_are_recovered_to_1e_4(patterns):
    """s <= 60 nonzeros, k = 1000, n = 4096, noise-free, the default (paper) settings."""
    truth = _sparse_rows(120, GRID[0] * GRID[1], 60, seed=1)
    measurements = (patterns.astype(np.float64) @ truth.T).astype(np.float32)
    result = reconstruct_transport(patterns, measurements, np.zeros(120), GRID)
    recovered = result.coefficients.toarray()
    lit = np.linalg.norm(truth, axis=1) > 0
    errors = np.linalg.norm(recovered - truth, axis=1)[lit] / np.linalg.norm(truth, axis=1)[lit]
    assert errors.max() < 1e-4
    assert np.abs(recovered[~lit]).max() == 0.0
    assert result.skipped == int((~lit).sum()) and result.lit == int(lit.sum())


def test_omp_option_also_recovers_sparse_rows(patterns):
    truth = _sparse_rows(10, GRID[0] * GRID[1], 30, seed=2)
    measurements = (patterns.astype(np.float64) @ truth.T).astype(np.float32)
    settings = TransportSettings(solver="omp")
    result = reconstruct_transport(patterns, measurements, np.zeros(10), GRID, settings)
    np.testing.assert_allclose(result.coefficients.toarray(), truth, atol=1e-4)


def test_db8_basis_recovers_rows_sparse_in_wavelets(patterns):
    """Eq. 9: a reflectance function that is a few smooth wavelets, dense in space."""
    basis = make_basis("db8", GRID)
    coefficients = _sparse_rows(8, GRID[0] * GRID[1], 40, seed=3)
    spatial = basis.synthesize_rows(coefficients)
    measurements = (patterns.astype(np.float64) @ spatial.T).astype(np.float32)
    settings = TransportSettings(basis="db8")
    result = reconstruct_transport(patterns, measurements, np.zeros(8), GRID, settings)
    np.testing.assert_allclose(result.coefficients.toarray(), coefficients, atol=1e-4)


def test_noise_level_stops_pixels_early_and_skips_pure_noise(patterns):
    rng = np.random.default_rng(4)
    truth = _sparse_rows(30, GRID[0] * GRID[1], 20, seed=4)
    truth[:5] = 0.0
    sigma = 0.05
    clean = patterns.astype(np.float64) @ truth.T
    up = (clean + truth.sum(axis=1)) / 2 + rng.normal(0, sigma / np.sqrt(2), clean.shape)
    down = (truth.sum(axis=1) - clean) / 2 + rng.normal(0, sigma / np.sqrt(2), clean.shape)
    noise = differential_noise(up, down)
    assert noise == pytest.approx(np.full(30, sigma), rel=0.15)
    result = reconstruct_transport(patterns, (up - down).astype(np.float32), noise, GRID)
    recovered = result.coefficients.toarray()
    assert result.skipped >= 5 and np.abs(recovered[:5]).max() == 0.0
    assert result.stopped.get("tolerance", 0) >= 20
    lit = np.linalg.norm(truth, axis=1) > 0
    errors = np.linalg.norm(recovered - truth, axis=1)[lit] / np.linalg.norm(truth, axis=1)[lit]
    assert np.median(errors) < 0.05


def test_transport_file_loads_with_scipy_and_round_trips(tmp_path):
    matrix = scipy.sparse.random(12, 20, density=0.2, random_state=0, format="csr")
    transport = LightTransport(matrix.astype(np.float32), (3, 4), (4, 5), "identity")
    path = tmp_path / "T.npz"
    transport.save(path)
    loaded = scipy.sparse.load_npz(path)
    assert loaded.format == "csr" and loaded.dtype == np.float32 and loaded.shape == (12, 20)
    again = load_transport(path)
    assert again.camera_shape == (3, 4) and again.projector_shape == (4, 5)
    np.testing.assert_array_equal(again.matrix.toarray(), matrix.toarray().astype(np.float32))


def test_relight_and_dual_are_t_l_and_t_transpose_c_in_any_basis():
    rng = np.random.default_rng(5)
    basis = make_basis("db8", (16, 16))
    coefficients = scipy.sparse.random(30, 256, density=0.05, random_state=1, format="csr")
    dense_t = basis.synthesize_rows(coefficients.toarray())  # T = X Ψ
    transport = LightTransport(coefficients, (5, 6), (16, 16), "db8")
    light = rng.random(256)
    camera = rng.random(30)
    np.testing.assert_allclose(transport.relight(light).ravel(), dense_t @ light, atol=1e-9)
    np.testing.assert_allclose(transport.dual(camera).ravel(), dense_t.T @ camera, atol=1e-9)
    np.testing.assert_allclose(transport.dual().ravel(), dense_t.sum(axis=0), atol=1e-9)
    with pytest.raises(DualpixError, match="does not match the projector grid"):
        transport.relight(np.ones(10))


def test_colour_transports_use_one_file_per_channel(tmp_path):
    grey = scipy.sparse.identity(4, format="csr", dtype=np.float32)
    channels = [LightTransport(grey * (c + 1), (2, 2), (2, 2)) for c in range(3)]
    paths = save_transports(tmp_path / "T.npz", channels)
    assert [p.name for p in paths] == ["T.R.npz", "T.G.npz", "T.B.npz"]
    loaded = load_transports(tmp_path / "T.npz")
    assert [t.matrix[0, 0] for t in loaded] == [1.0, 2.0, 3.0]


def _transport_scan(path, truth, camera_shape, held_out=5, seed=6):
    """A noise-free transport acquisition of a known T, with validation patterns."""
    known_transport_scan(path, truth, GRID, camera_shape, 400, held_out, seed)


def test_scan_file_to_transport_to_validation(tmp_path):
    truth = _sparse_rows(6 * 5, GRID[0] * GRID[1], 10, seed=7)
    path = tmp_path / "scan.h5"
    _transport_scan(path, truth, (6, 5))
    acquisition = read_acquisition(path)
    assert acquisition.validation is not None and len(acquisition.validation.positive) == 5
    (transport,) = transport_from_scan(acquisition)
    np.testing.assert_allclose(transport.matrix.toarray(), truth, atol=1e-4)
    report = validate([transport], acquisition)
    assert report.patterns == 5
    assert report.relative_error < 1e-4 and report.differential_error < 1e-4
    assert report.psnr_db > 80


def test_validation_notices_a_wrong_transport_and_a_missing_validation_set(tmp_path):
    truth = _sparse_rows(6 * 5, GRID[0] * GRID[1], 10, seed=8)
    path = tmp_path / "scan.h5"
    _transport_scan(path, truth, (6, 5))
    acquisition = read_acquisition(path)
    wrong = LightTransport(scipy.sparse.csr_matrix(truth * 1.1), (6, 5), GRID)
    assert validate([wrong], acquisition).relative_error == pytest.approx(0.1, rel=1e-3)
    bare = tmp_path / "bare.h5"
    _transport_scan(bare, truth, (6, 5), held_out=0)
    with pytest.raises(DualpixError, match="no validation patterns"):
        validate([wrong], read_acquisition(bare))


def test_settings_are_checked():
    with pytest.raises(DualpixError, match=r"unknown basis 'fourier'; use one of .*auto"):
        TransportSettings(basis="fourier")
    with pytest.raises(DualpixError, match="at least the sparsity"):
        TransportSettings(pool=10)
    with pytest.raises(DualpixError, match=r"basis auto .* held-back patterns: give held_back > 0"):
        TransportSettings(basis="auto", held_back=0.0)


def test_wavelet_level_is_stored_and_transposed_images_are_refused(tmp_path):
    coefficients = scipy.sparse.random(6, 32 * 16, density=0.1, random_state=2, format="csr")
    transport = LightTransport(coefficients, (2, 3), (32, 16), "db8", level=2)
    transport.save(tmp_path / "T.npz")
    loaded = load_transport(tmp_path / "T.npz")
    assert loaded.level == 2
    light = np.random.default_rng(0).random((32, 16))
    np.testing.assert_allclose(loaded.relight(light), transport.relight(light))
    with pytest.raises(DualpixError, match="does not match the projector grid"):
        loaded.relight(light.T)
    with pytest.raises(DualpixError, match="does not match the camera"):
        loaded.dual(np.ones((3, 2)))


def test_worker_processes_give_the_same_transport_as_one_process(patterns):
    truth = _sparse_rows(40, GRID[0] * GRID[1], 30, seed=9)
    measurements = (patterns.astype(np.float64) @ truth.T).astype(np.float32)
    results = [
        reconstruct_transport(
            patterns, measurements, np.zeros(40), GRID, TransportSettings(block=8, workers=w)
        ).coefficients
        for w in (1, 2)
    ]
    assert (results[0] != results[1]).nnz == 0


def _blobs(count: int, sigma: float, seed: int) -> np.ndarray:
    """Rows that are Gaussian spots on the grid: a defocused direct footprint for small
    ``sigma`` (a few cells, sparse in space), diffuse interreflection for large (smooth)."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[: GRID[0], : GRID[1]]
    rows = np.zeros((count, GRID[0] * GRID[1]))
    for row in rows:
        cy, cx = rng.uniform(8, GRID[0] - 8, 2)
        spot = np.exp(-((yy - cy) ** 2 + (xx - cx) ** 2) / (2 * sigma**2))
        row[:] = np.where(spot > 1e-3, spot, 0.0).ravel() * rng.uniform(0.5, 1.0)
    return rows


def test_auto_basis_keeps_space_for_direct_light_and_db8_for_diffuse_light(patterns):
    """Per pixel, auto keeps the single-basis result that promises the least relighting error.

    One block of direct pixels, one of diffuse ones: auto pursues a block in DB8 only for its
    pixels that did not reach their noise level in space, and a pursuit's float32 products (so
    a sensitive pixel's result) depend on which pixels share its block.
    """
    truth = np.vstack([_blobs(10, 0.7, seed=10), _blobs(10, 10.0, seed=11)])
    measurements = (patterns.astype(np.float64) @ truth.T).astype(np.float32)
    flood = truth.sum(axis=1)
    runs_settings = {
        b: TransportSettings(basis=b, block=10, global_light=False)
        for b in ("identity", "db8", "auto")
    }
    runs = {
        basis: reconstruct_transport(
            patterns, measurements, np.zeros(20), GRID, settings, flood=flood
        )
        for basis, settings in runs_settings.items()
    }
    auto = runs["auto"]
    chosen = np.array(TransportSettings(basis="auto").bases)[auto.basis]
    assert list(chosen) == ["identity"] * 10 + ["db8"] * 10
    for pixel, basis in enumerate(chosen):
        alone = runs[str(basis)]
        assert auto.error[pixel] == alone.error[pixel]
        assert (auto.coefficients[pixel] != alone.coefficients[pixel]).nnz == 0
    assert np.all(runs["db8"].error[10:] < 0.5 * runs["identity"].error[10:])
    with pytest.raises(DualpixError, match="flood-lit value too: give flood"):
        reconstruct_transport(patterns, measurements, np.zeros(20), GRID, runs_settings["auto"])


def _mixed(seed: int) -> tuple[LightTransport, np.ndarray]:
    """A mixed transport on a 16 x 16 grid (rows in identity, db8 or haar) and its dense T."""
    rng = np.random.default_rng(seed)
    grid, cells = (16, 16), 256
    coefficients = scipy.sparse.random(30, cells, density=0.05, random_state=seed, format="csr")
    bases = (("identity", None), ("db8", None), ("haar", 2))
    row_basis = rng.integers(0, len(bases), 30).astype(np.uint8)
    dense = coefficients.toarray()
    for index, (name, level) in enumerate(bases):
        rows = row_basis == index
        dense[rows] = make_basis(name, grid, level).synthesize_rows(dense[rows])
    transport = LightTransport(coefficients, (5, 6), grid, MIXED, bases=bases, row_basis=row_basis)
    return transport, dense


def test_relight_and_dual_of_a_mixed_transport_are_those_of_its_dense_t():
    transport, dense = _mixed(seed=12)
    rng = np.random.default_rng(13)
    light, camera = rng.random(256), rng.random(30)
    relit, dual = transport.relight(light).ravel(), transport.dual(camera).ravel()
    np.testing.assert_allclose(relit, dense @ light, atol=1e-9)
    np.testing.assert_allclose(dual, dense.T @ camera, atol=1e-9)
    np.testing.assert_allclose(transport.dual().ravel(), dense.sum(axis=0), atol=1e-9)
    assert np.dot(relit, camera) == pytest.approx(np.dot(light, dual), rel=1e-12)
    nonempty = np.diff(transport.matrix.indptr) > 0
    counts = np.bincount(transport.row_basis[nonempty], minlength=3).tolist()
    assert list(transport.pixels_per_basis().values()) == counts


def test_mixed_transport_file_round_trips_and_still_loads_with_scipy(tmp_path):
    transport, dense = _mixed(seed=14)
    paths = save_transports(tmp_path / "T.npz", [transport] * 3)
    assert scipy.sparse.load_npz(paths[0]).shape == (30, 256)
    np.testing.assert_array_equal(
        scipy.sparse.load_npz(paths[0]).toarray(), transport.matrix.toarray().astype(np.float32)
    )
    for loaded in load_transports(tmp_path / "T.npz"):
        assert loaded.basis == MIXED and loaded.bases == transport.bases
        np.testing.assert_array_equal(loaded.row_basis, transport.row_basis)
        light = np.random.default_rng(15).random((16, 16))
        np.testing.assert_allclose(loaded.relight(light).ravel(), dense @ light.ravel(), atol=1e-6)


def _rewritten(tmp_path, source, **changes):
    """A copy of transport file ``source`` with keys changed (None: removed)."""
    with np.load(source) as contents:
        arrays = dict(contents)
    for key, value in changes.items():
        if value is None:
            del arrays[key]
        else:
            arrays[key] = value
    target = tmp_path / "bad.npz"
    np.savez(target, **arrays)
    return target


def test_damaged_mixed_files_are_one_line_errors(tmp_path):
    transport, _ = _mixed(seed=16)
    path = tmp_path / "T.npz"
    transport.save(path)
    cases = [
        ({"row_basis": None}, "not a dualpix light transport file"),
        ({"levels": np.zeros(2, np.int64)}, "not a dualpix light transport file"),
        ({"row_basis": np.full(30, 3, np.uint8)}, "row_basis must give each of the 30"),
        ({"row_basis": np.zeros(29, np.uint8)}, "row_basis must give each of the 30"),
    ]
    for changes, message in cases:
        bad = _rewritten(tmp_path, path, **changes)
        with pytest.raises(DualpixError, match=message) as caught:
            load_transport(bad)
        assert str(caught.value).startswith(str(bad)) and "\n" not in str(caught.value)
    unknown = load_transport(_rewritten(tmp_path, path, bases=np.array(["identity", "db8", "x"])))
    with pytest.raises(DualpixError, match="unknown wavelet 'x'"):
        unknown.relight(np.ones(256))
    with pytest.raises(DualpixError, match="only a mixed one, has bases and row_basis"):
        LightTransport(transport.matrix, (5, 6), (16, 16), "db8", row_basis=transport.row_basis)
