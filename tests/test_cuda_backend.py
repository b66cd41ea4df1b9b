"""The solver on another array module: CuPy on a GPU gives the numpy results (float32)."""

import numpy as np
import pytest

from dualpix.errors import DualpixError
from dualpix.patterns import PatternSet, bernoulli_signs
from dualpix.reconstruction.backend import array_module
from dualpix.reconstruction.operators import HadamardOperator, make_basis
from dualpix.reconstruction.solvers.batched import Rule
from dualpix.reconstruction.transport import blocks
from dualpix.reconstruction.transport.atoms import DenseAtoms, HadamardAtoms
from dualpix.reconstruction.transport.block_solver import solve_block, solve_in_bases
from dualpix.reconstruction.transport.blocks import BlockProblem
from dualpix.reconstruction.transport.global_light import global_model
from dualpix.reconstruction.transport.reconstruct import TransportSettings, reconstruct_transport

GRID = (32, 32)
CUPY_HAS = {
    "abs", "all", "any", "arange", "argmax", "argpartition", "argsort", "asarray",
    "ascontiguousarray", "broadcast_to", "concatenate", "cumsum", "diagonal", "einsum", "empty",
    "eye", "flatnonzero", "float32", "float64", "full", "inf", "int8", "int64", "matmul", "max",
    "maximum", "mean", "minimum", "nonzero", "ones", "pad", "partition", "searchsorted", "sqrt",
    "subtract", "sum", "take", "take_along_axis", "uint8", "where", "zeros", "zeros_like",
}  # fmt: skip
"""what the solver may call on its array module: each is in CuPy's documented API"""


class _Linalg:
    cholesky, inv, lstsq, solve = (
        np.linalg.cholesky,
        np.linalg.inv,
        np.linalg.lstsq,
        np.linalg.solve,
    )


class CupyLike:
    """numpy, restricted to what CuPy also offers (argsort takes no kind but 'stable')."""

    linalg = _Linalg

    def __getattr__(self, name: str):
        if name not in CUPY_HAS:
            raise AttributeError(f"the solver uses xp.{name}, which CuPy lacks")
        return getattr(np, name)

    @staticmethod
    def argsort(values, axis=-1, kind=None):
        assert kind in (None, "stable")
        return np.argsort(values, axis=axis, kind="stable")


def _problem(seed: int = 4):
    rng = np.random.default_rng(seed)
    signs = bernoulli_signs(seed, GRID, 300).astype(np.float32)
    truth = np.zeros((40, GRID[0] * GRID[1]))
    for row in truth:
        row[rng.choice(truth.shape[1], rng.integers(1, 25), replace=False)] = rng.uniform(0.1, 1)
    return signs, truth, (truth @ signs.T.astype(np.float64)).astype(np.float32)


def test_the_solver_needs_only_what_cupy_has():
    signs, _, y = _problem()
    atoms = DenseAtoms(np.ascontiguousarray(signs.T))
    arguments = (y, np.full(len(y), 1e-6), GRID, Rule("romp", 150, 15, 10), 300, 0.1)
    expected = solve_block(atoms, *arguments, np)
    restricted = solve_block(atoms.on(CupyLike()), *arguments, CupyLike())
    for name in ("cells", "values", "size", "stopped"):
        np.testing.assert_array_equal(getattr(restricted, name), getattr(expected, name))


def test_choosing_between_bases_needs_only_what_cupy_has():
    """Sparse rows and smooth ones (wide spots), so that some pixels are pursued in DB8 too."""
    signs, truth, _ = _problem()
    yy, xx = np.mgrid[: GRID[0], : GRID[1]]
    for row, centre in zip(truth[::2], np.linspace(4, 28, 20), strict=True):
        row[:] = np.exp(-((yy - centre) ** 2 + (xx - 16) ** 2) / 50.0).ravel()
    y = (truth @ signs.T.astype(np.float64)).astype(np.float32)
    bases = [make_basis(name, GRID) for name in ("identity", "db8")]
    atoms = [DenseAtoms(np.ascontiguousarray(basis.analyze_rows(signs).T)) for basis in bases]
    totals = [basis.forward(np.ones(GRID[0] * GRID[1], np.float32)) for basis in bases]
    arguments = (totals, y, np.full(len(y), 1e-6), truth.sum(axis=1), GRID)
    arguments += (Rule("romp", 150, 15, 10), 300, 0.1)
    expected, chosen = solve_in_bases(atoms, *arguments, np)
    on_cupy = [one.on(CupyLike()) for one in atoms]
    restricted, restricted_chosen = solve_in_bases(on_cupy, *arguments, CupyLike())
    assert 0 < chosen.sum() < len(y)
    np.testing.assert_array_equal(restricted_chosen, chosen)
    for name in ("cells", "values", "size", "stopped", "error"):
        np.testing.assert_array_equal(getattr(restricted, name), getattr(expected, name))


def test_the_global_part_needs_only_what_cupy_has(monkeypatch):
    """A block whose pixels also see smooth light from every cell: the whole block path with
    the global part (both pursuits, the derived screening, the joint fit) on the restricted
    module gives numpy's bits."""
    signs, truth, _ = _problem()
    yy, xx = np.mgrid[: GRID[0], : GRID[1]] / GRID[0]
    smooth = np.exp(-((xx - 0.3) ** 2 + (yy - 0.6) ** 2) / 0.2).ravel()
    truth = truth + 0.3 * truth.sum(axis=1, keepdims=True) * smooth / smooth.sum()
    lit = (signs > 0).astype(np.float64)
    up, down = lit @ truth.T, (1.0 - lit) @ truth.T
    y = (up - down).T.astype(np.float32)
    flood = up.mean(axis=0) + down.mean(axis=0)
    atoms = DenseAtoms(np.ascontiguousarray(signs.T))
    _global_block_on_cupy_like(monkeypatch, atoms, global_model(signs, GRID, None).seen, y, flood)


def _global_block_on_cupy_like(monkeypatch, atoms, seen, y, flood) -> None:
    """One block with the global part solved on numpy and on the restricted module: the same
    bits, and some pixels with tent weights."""
    totals = np.ones(atoms.shape[0], np.float32)
    rule = Rule("romp", 150, 15, 3)  # short: pixels that end at it are pursued again
    arguments = (np.full(len(y), 1e-6), flood, np.full(len(y), 1e-4))
    expected = BlockProblem((atoms,), (totals,), GRID, rule, 300, 0.1, seen=seen).solve(
        y, *arguments
    )
    monkeypatch.setattr(blocks, "array_module", lambda device: CupyLike())
    restricted = BlockProblem((atoms,), (totals,), GRID, rule, 300, 0.1, seen=seen).solve(
        y, *arguments
    )
    assert np.any(expected.weights)
    for name, value in expected._asdict().items():
        np.testing.assert_array_equal(getattr(restricted, name), value)


def test_hadamard_atoms_need_only_what_cupy_has(monkeypatch):
    """Aᵀ of scrambled Hadamard rows through the transform, on the restricted module: the block
    path (screening, pools, pursuits, the global part's tables) gives numpy's bits."""
    patterns = PatternSet("hadamard-scrambled", GRID, 300, seed=4)
    signs = patterns.signs().astype(np.float32)
    rng = np.random.default_rng(4)
    truth = np.zeros((40, signs.shape[1]))
    for row in truth:
        row[rng.choice(truth.shape[1], rng.integers(1, 25), replace=False)] = rng.uniform(0.1, 1)
    truth += 0.2 * truth.sum(axis=1, keepdims=True) / truth.shape[1]  # light from everywhere
    y = (truth @ signs.T.astype(np.float64)).astype(np.float32)
    operator = HadamardOperator.of(patterns)
    seen = global_model(operator, GRID, None).seen
    _global_block_on_cupy_like(monkeypatch, HadamardAtoms(operator), seen, y, truth.sum(axis=1))


def test_device_cuda_without_cupy_is_one_line():
    try:
        import cupy  # noqa: F401
    except ImportError:
        with pytest.raises(DualpixError, match=r"--device cuda needs CuPy: pip install"):
            array_module("cuda")
    else:
        pytest.skip("CuPy is installed")
    with pytest.raises(DualpixError, match="unknown device 'tpu'"):
        TransportSettings(array_device="tpu")


def test_cuda_gives_the_cpu_transport_to_float32_precision():
    try:
        array_module("cuda")
    except DualpixError as error:
        pytest.skip(str(error))
    signs, truth, y = _problem()
    results = [
        reconstruct_transport(
            signs, y.T.copy(), np.zeros(len(y)), GRID, TransportSettings(array_device=device)
        ).coefficients.toarray()
        for device in ("cpu", "cuda")
    ]
    np.testing.assert_allclose(results[1], results[0], atol=1e-4)
    np.testing.assert_allclose(results[1], truth, atol=1e-4)
