"""The batched pursuit engine: the same pursuits as the per-pixel solvers, many at once."""

import numpy as np
import pytest

from dualpix.reconstruction.solvers import comparable_group, omp, romp
from dualpix.reconstruction.solvers.batched import (
    HELD_BACK_PATIENCE,
    STEADY_HELD_BACK,
    STOP_REASONS,
    Rule,
    batch_pursuit,
    comparable_groups,
)

K, N, PIXELS, POOL = 300, 1500, 24, 200


@pytest.fixture(scope="module")
def problem():
    """±1 patterns, sparse rows (5..40 nonzeros), pools holding each support and the cells
    most correlated with the measurements; the first 4 pixels are noisy."""
    rng = np.random.default_rng(0)
    signs = rng.choice([-1.0, 1.0], (K, N)).astype(np.float32)
    truth = np.zeros((PIXELS, N))
    pools = np.empty((PIXELS, POOL), dtype=np.intp)
    for row, pool in zip(truth, pools, strict=True):
        count = rng.integers(5, 41)
        support = rng.choice(N, count, replace=False)
        row[support] = rng.uniform(0.1, 1.0, count)
        ranked = np.argsort(-np.abs(signs.T @ (signs @ row)))
        pool[:] = np.concatenate([support, ranked[~np.isin(ranked, support)]])[:POOL]
    y = (truth @ signs.T.astype(np.float64)).astype(np.float32)
    y[:4] += rng.normal(0, 0.3, (4, K)).astype(np.float32)
    return signs, y, pools, np.ascontiguousarray(signs.T)[pools], truth


@pytest.mark.parametrize("solver", ["romp", "omp"])
def test_same_supports_stops_and_coefficients_as_the_per_pixel_solvers(problem, solver):
    signs, y, pools, atoms, _ = problem
    iterations = 10 if solver == "romp" else 60
    result = batch_pursuit(atoms, y, np.full(PIXELS, 1e-6), Rule(solver, 60, 8, iterations))
    for b in range(PIXELS):
        columns = signs[:, pools[b]]
        if solver == "romp":
            single = romp(columns, y[b], 60, 8, iterations, 1e-6)
        else:
            single = omp(columns, y[b], 60, iterations, 1e-6)
        support = result.positions[b, : result.size[b]]
        assert list(support) == list(single.support)
        assert STOP_REASONS[result.stopped[b]] == single.stopped
        assert result.iterations[b] == single.iterations
        np.testing.assert_allclose(
            result.coefficients[b, : result.size[b]], single.coefficients[support], atol=1e-9
        )


@pytest.mark.parametrize("held", [30, 100])
def test_held_back_rows_choose_the_support_which_is_then_fitted_on_all_rows(problem, held):
    """The support is the iterate predicting the held-back rows best, found by stopping
    HELD_BACK_PATIENCE iterations after it (one fewer from STEADY_HELD_BACK held-back rows on);
    its coefficients are least squares on every row."""
    signs, y, pools, atoms, _ = problem
    fit, noisy = K - held, 4  # noise-free pixels predict their held-back rows to round-off
    patience = HELD_BACK_PATIENCE - (held >= STEADY_HELD_BACK)
    result = batch_pursuit(atoms[:noisy], y[:noisy], np.zeros(noisy), Rule("romp", 60, 8, 10), fit)
    for b in range(noisy):
        columns = signs[:, pools[b]].astype(np.float64)
        best, best_error = 0, np.inf
        for iterations in range(1, 11):
            step = romp(columns[:fit], y[b, :fit], 60, 8, iterations)
            error = np.linalg.norm(y[b, fit:] - columns[fit:] @ step.coefficients)
            if error < best_error:
                best, best_error, support = iterations, error, step.support
            elif iterations - best >= patience:
                break
        assert list(result.positions[b, : result.size[b]]) == list(support)
        everything, *_ = np.linalg.lstsq(columns[:, support], y[b], rcond=None)
        np.testing.assert_allclose(result.coefficients[b, : result.size[b]], everything, rtol=1e-9)
        fitted = columns[:, support] @ everything
        np.testing.assert_allclose(result.residual[b], y[b] - fitted, atol=1e-4)


def test_held_back_rows_stop_a_noisy_pursuit_before_it_fits_the_noise():
    rng = np.random.default_rng(21)
    n, s, k = 512, 8, 300
    signs = rng.choice([-1.0, 1.0], (k, n)).astype(np.float32)
    x = np.zeros(n)
    x[rng.choice(n, s, replace=False)] = rng.uniform(1, 2, s) * rng.choice([-1, 1], s)
    y = (signs @ x + rng.normal(0, 2.0, k)).astype(np.float32)[None]
    atoms = np.ascontiguousarray(signs.T)[None]
    rule = Rule("romp", 60, 4, 60)
    full = batch_pursuit(atoms, y, np.zeros(1), rule)
    checked = batch_pursuit(atoms, y, np.zeros(1), rule, fit=240)
    assert STOP_REASONS[checked.stopped[0]] == "check" and checked.size[0] < full.size[0]
    errors = []
    for result in (full, checked):
        estimate = np.zeros(n)
        estimate[result.positions[0, : result.size[0]]] = result.coefficients[0, : result.size[0]]
        errors.append(np.linalg.norm(estimate - x))
    assert errors[1] < errors[0]


def test_noise_free_sparse_rows_are_recovered_exactly(problem):
    _, y, pools, atoms, truth = problem
    result = batch_pursuit(atoms[4:], y[4:], np.full(PIXELS - 4, 1e-6), Rule("romp", 60, 8, 10))
    assert np.all(result.stopped == STOP_REASONS.index("tolerance"))
    recovered = np.zeros((PIXELS - 4, N))
    for b, (pool, positions) in enumerate(zip(pools[4:], result.positions, strict=True)):
        size = result.size[b]
        recovered[b, pool[positions[:size]]] = result.coefficients[b, :size]
    np.testing.assert_allclose(recovered, truth[4:], atol=1e-5)


def test_duplicate_atoms_are_left_out_and_the_fit_stays_exact():
    rng = np.random.default_rng(1)
    signs = rng.choice([-1.0, 1.0], (200, 40)).astype(np.float32)
    atoms = np.concatenate([signs.T, signs.T[:10]])[None].repeat(3, axis=0)  # cells 40-49 repeat
    x = np.zeros(50)
    x[[0, 3, 7, 12]] = [1.0, 0.5, 0.25, 2.0]
    y = np.repeat((signs.astype(np.float64) @ x[:40])[None].astype(np.float32), 3, axis=0)
    result = batch_pursuit(atoms, y, np.full(3, 1e-6), Rule("romp", 30, 30, 10))
    for b in range(3):
        support = result.positions[b, : result.size[b]]
        assert len(set(support % 40)) == len(support)  # never a cell and its copy
        assert np.linalg.norm(result.residual[b]) < 1e-4 * np.linalg.norm(y[b])


def test_comparable_groups_are_romp_s_rule_row_by_row():
    rng = np.random.default_rng(2)
    values = np.sort(rng.exponential(1.0, (200, 30)), axis=1)[:, ::-1]
    values[::7, 20:] = 0.0
    values[3] = 0.0
    values[5, :10] = 1.0  # ties
    caps = rng.integers(0, 12, 200)
    start, length = comparable_groups(values, caps)
    for row, cap, first, count in zip(values, caps, start, length, strict=True):
        expected = comparable_group(row[row > 0], cap) if cap > 0 else np.empty(0)
        assert count == len(expected)
        if count:
            assert first == expected[0]
