"""S X and Sᵀ Y for a block of many signals: the fast Walsh-Hadamard operator of
hadamard-scrambled rows against the dense float32 product with the same rows (the baseline,
measured in the same run), both on one thread as the transport workers run them.

A transport block is 256 camera pixels: Sᵀ Y is their correlations with every cell (Y is
k x 256), S X the predictions of 256 candidate rows. Times are the best of ``--rounds``; the
dense matrix is formed once, outside the timing (it costs 4 k n bytes: the memory the fast
operator saves).

    python benchmarks/pattern_operator.py [--signals B] [--rounds R] [--patterns K]
"""

import argparse
import json
import os
import time

import numpy as np
from threadpoolctl import threadpool_limits

from dualpix.patterns import PatternSet
from dualpix.reconstruction.operators import HadamardOperator, PatternOperator

GRIDS = ((64, 64), (256, 256))


def _best(call, rounds: int) -> float:
    best = float("inf")
    for _ in range(rounds):
        started = time.perf_counter()
        call()
        best = min(best, time.perf_counter() - started)
    return best


def _case(grid, count: int, signals: int, rounds: int) -> list[dict]:
    patterns = PatternSet("hadamard-scrambled", grid, count, seed=1)
    fast = HadamardOperator.of(patterns)
    dense = PatternOperator(patterns.signs().astype(np.float32))
    rng = np.random.default_rng(0)
    x = rng.standard_normal((patterns.cells, signals)).astype(np.float32)
    y = rng.standard_normal((count, signals)).astype(np.float32)
    scale = float(np.abs(dense.adjoint(y)).max())
    agree = float(np.abs(fast.adjoint(y) - dense.adjoint(y)).max()) / scale
    rows = []
    for name, fast_call, dense_call in (
        ("S X", lambda: fast.forward(x), lambda: dense.forward(x)),
        ("S^T Y", lambda: fast.adjoint(y), lambda: dense.adjoint(y)),
    ):
        fast_s, dense_s = _best(fast_call, rounds), _best(dense_call, rounds)
        rows.append(
            {
                "grid": f"{grid[1]}x{grid[0]}",
                "product": name,
                "patterns": count,
                "signals": signals,
                "fast_s": round(fast_s, 4),
                "dense_s": round(dense_s, 4),
                "speedup": round(dense_s / fast_s, 2),
                "dense_matrix_mib": round(4 * count * patterns.cells / 2**20, 1),
                "relative_difference": agree,
            }
        )
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--signals", type=int, default=256)
    parser.add_argument("--patterns", type=int, default=1000)
    parser.add_argument("--rounds", type=int, default=5)
    args = parser.parse_args()
    load_before = os.getloadavg()[0]
    with threadpool_limits(1):
        rows = [
            row for grid in GRIDS for row in _case(grid, args.patterns, args.signals, args.rounds)
        ]
    load = os.getloadavg()[0]
    print(
        f"load average {load_before:.2f} before, {load:.2f} after; one thread; best of "
        f"{args.rounds}; float32"
    )
    print(f"{'grid':<9} {'product':<7} {'k':>5} {'B':>4} {'fast s':>8} {'dense s':>8} {'x':>6}")
    for row in rows:
        print(
            f"{row['grid']:<9} {row['product']:<7} {row['patterns']:>5} {row['signals']:>4} "
            f"{row['fast_s']:>8.4f} {row['dense_s']:>8.4f} {row['speedup']:>6.2f}"
        )
    print(json.dumps({"benchmark": "pattern_operator", "load": load, "rows": rows}))


if __name__ == "__main__":
    main()
