"""Full-transport reconstruction: every camera pixel's reflectance function from C = T L.

All pixels share the patterns, so pixels are solved in blocks: one matrix product gives every
correlation Aᵀ yᵢ of a block at once, and the pursuits of a block's pixels run together as
batched array operations (``block_solver``, ``solvers.batched``). Each pixel stops at its
own noise level, estimated from the data itself (``reconstruction.noise``); pixels whose
measurements are indistinguishable from noise are skipped.

The output's bits depend only on the inputs: Aᵀ is formed on one BLAS thread per block of
patterns, every block is solved on one BLAS thread wherever it runs, and blocks are assembled
in block order whatever order they finish in (``transport.runners``).
"""

import math
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, replace
from typing import NamedTuple

import numpy as np
import scipy.sparse

from dualpix.errors import DualpixError
from dualpix.reconstruction.backend import (
    ARRAY_DEVICES,
    Products,
    fixed_products,
    one_blas_thread,
)
from dualpix.reconstruction.noise import differential_noise
from dualpix.reconstruction.operators import (
    ANALYSIS_CHUNK,
    Basis,
    HadamardOperator,
    acquisition_operator,
    make_basis,
)
from dualpix.reconstruction.solvers.batched import STOP_REASONS, Rule
from dualpix.reconstruction.transport.atoms import DenseAtoms, HadamardAtoms
from dualpix.reconstruction.transport.block_solver import RESIDUAL_FLOOR
from dualpix.reconstruction.transport.blocks import BlockProblem, Runner
from dualpix.reconstruction.transport.global_light import global_model, shared_weights
from dualpix.reconstruction.transport.light_transport import MAX_GLOBAL_FUNCTIONS
from dualpix.reconstruction.transport.runners import open_runner

SOLVERS = ("romp", "omp")
BASES = ("identity", "db8", "haar")
AUTO = "auto"
AUTO_BASES = ("identity", "db8")
"""what ``basis="auto"`` chooses from, per pixel: Eq. 8 first (the paper's usual case), Eq. 9"""
NOISE_SIGMAS = 3.0
"""a pixel is lit when its energy exceeds pure noise by this many standard deviations"""


@dataclass(frozen=True)
class TransportSettings:
    """Defaults are the paper's: ROMP in space (Eq. 8), 15 atoms x 10 iterations."""

    solver: str = "romp"
    basis: str = "identity"
    """one of BASES, or "auto": per pixel, whichever of AUTO_BASES predicts its held-back rows
    and flood-lit value better (about the time of both; a mixed transport)"""
    sparsity: int = 150
    group_cap: int = 15
    max_iterations: int = 10
    pool: int | None = None
    """screening pool per pixel; None means 2 x sparsity"""
    block: int = 256
    """camera pixels whose correlations are computed in one product: one task"""
    held_back: float = 0.1
    """share of the patterns each pixel holds back to decide where its pursuit stops; 0: off"""
    array_device: str = "cpu"
    """"cpu" (numpy) or "cuda" (CuPy)"""
    workers: int | None = None
    """solve on a local dask cluster of this many processes; None: threads of this process"""
    scheduler: str | None = None
    """solve on the dask cluster whose scheduler is at this address"""
    global_light: bool = True
    """model each row as sparse cells plus smooth tents (``global_light``): interreflection and
    every other light that reaches a pixel from many cells; False: sparse rows only (Eq. 8)"""
    global_nodes: int | None = None
    """tent nodes per side of the pattern grid; None: chosen from the number of patterns"""

    def __post_init__(self) -> None:
        if self.solver not in SOLVERS:
            raise DualpixError(f"unknown solver {self.solver!r}; use one of {', '.join(SOLVERS)}")
        if self.basis not in (*BASES, AUTO):
            raise DualpixError(
                f"unknown basis {self.basis!r}; use one of {', '.join((*BASES, AUTO))}"
            )
        if self.array_device not in ARRAY_DEVICES:
            raise DualpixError(
                f"unknown device {self.array_device!r}; use one of {', '.join(ARRAY_DEVICES)}"
            )
        if self.workers is not None and self.workers < 1:
            raise DualpixError(f"--workers {self.workers} must be at least 1")
        if self.workers is not None and self.scheduler is not None:
            raise DualpixError("give --workers (a local cluster) or --scheduler, not both")
        most = math.isqrt(MAX_GLOBAL_FUNCTIONS)
        if self.global_nodes is not None and not 1 <= self.global_nodes <= most:
            raise DualpixError(
                f"--global-nodes {self.global_nodes} must be from 1 to {most}: a transport file "
                f"holds at most {MAX_GLOBAL_FUNCTIONS} tents"
            )
        for name in ("sparsity", "group_cap", "max_iterations", "block"):
            if getattr(self, name) < 1:
                raise DualpixError(f"--{name.replace('_', '-')} must be at least 1")
        if not (0.0 <= self.held_back < 0.5):
            raise DualpixError(f"held_back {self.held_back} must be in [0, 0.5)")
        if self.pool is not None and self.pool < self.sparsity:
            raise DualpixError(f"--pool {self.pool} must be at least the sparsity")
        if self.basis == AUTO and self.held_back == 0:
            raise DualpixError(
                "basis auto compares the bases on held-back patterns: give held_back > 0 "
                "(the default 0.1 holds back 10 %)"
            )

    @property
    def bases(self) -> tuple[str, ...]:
        """The bases each pixel is solved in, the preferred first."""
        return AUTO_BASES if self.basis == AUTO else (self.basis,)

    @property
    def rule(self) -> Rule:
        """OMP gets max iterations x group cap single-atom steps: ROMP's atom budget."""
        iterations = self.max_iterations * (self.group_cap if self.solver == "omp" else 1)
        return Rule(self.solver, self.sparsity, self.group_cap, iterations)


@dataclass(frozen=True)
class TransportResult:
    coefficients: scipy.sparse.csr_matrix
    """camera pixels x cells, each row in its pixel's basis"""
    global_functions: np.ndarray | None
    """the global part's tents W (m, n), or None without one"""
    global_weights: np.ndarray | None
    """per camera pixel, its weights of the tents (r, m): T = coefficients Ψ + weights W"""
    basis: np.ndarray
    """per camera pixel, the index into the settings' ``bases`` of its basis (0 if skipped)"""
    error: np.ndarray
    """per camera pixel, its held-back rows' prediction error (NaN if skipped)"""
    lit: int
    skipped: int
    iterations: np.ndarray
    stopped: dict


class Channel(NamedTuple):
    """One channel's data: y₊ − y₋ (k x r), the noise level per pixel (r,) and, where known,
    each pixel's flood-lit value T 1 (r,): the mean of y₊ + y₋ less twice the dark level."""

    measurements: np.ndarray
    noise: np.ndarray
    flood: np.ndarray | None = None


def reconstruct_transport(
    signs: np.ndarray | HadamardOperator,
    measurements: np.ndarray,
    noise: np.ndarray,
    projector_shape: tuple[int, int],
    settings: TransportSettings = TransportSettings(),
    progress=None,
    flood: np.ndarray | None = None,
    camera_shape: tuple[int, int] | None = None,
) -> TransportResult:
    """Solve yᵢ = A tᵢ for every pixel column of ``measurements`` (k x r).

    ``signs`` is the k x n ±1 pattern matrix (or, for Walsh-Hadamard rows, their fast operator:
    then Aᵀ is never formed in the spatial basis), ``noise`` the per-pixel noise level (r,),
    ``flood`` the per-pixel flood-lit value (r,), which the global part and ``basis="auto"``
    need (without it, rows are sparse only). ``camera_shape`` lays the r pixels out as the
    camera's image (row-major), so that the global part's weights are shared among neighbours
    (:func:`~dualpix.reconstruction.transport.global_light.shared_weights`); without it all
    pixels share them as one group. ``progress(done, total)`` is called after each block.
    """
    if camera_shape is not None and (
        len(camera_shape) != 2 or min(camera_shape) < 1 or math.prod(camera_shape) != np.size(noise)
    ):
        raise DualpixError(
            f"camera shape {camera_shape} does not hold the {np.size(noise)} pixels measured"
        )
    channel = Channel(measurements, noise, flood)
    (result,) = _reconstruct(signs, [channel], projector_shape, settings, progress, camera_shape)
    return result


def _reconstruct(
    patterns: np.ndarray | HadamardOperator,
    channels: Iterable[Channel],
    projector_shape: tuple[int, int],
    settings: TransportSettings,
    progress,
    camera_shape: tuple[int, int] | None,
) -> Iterator[TransportResult]:
    """Each channel solved in turn with one Aᵀ per basis and one runner; ``camera_shape``
    (or None) is how the channels' pixels lie in the image."""
    bases = [make_basis(name, projector_shape) for name in settings.bases]
    n = patterns.shape[1]
    with fixed_products() as products:  # the same Aᵀ bits at any load and core count
        atoms = tuple(_atoms(patterns, basis, products) for basis in bases)
        totals = tuple(basis.forward(np.ones(n, np.float32)) for basis in bases)
    pool = min(n, settings.pool or 2 * settings.sparsity)
    model = (
        global_model(patterns, projector_shape, settings.global_nodes)
        if settings.global_light
        else None
    )
    problem = BlockProblem(
        atoms,
        totals,
        projector_shape,
        settings.rule,
        pool,
        settings.held_back,
        settings.array_device,
        None if model is None else model.seen,
    )
    with open_runner(problem, settings.workers, settings.scheduler) as run:
        for channel in channels:
            if len(bases) > 1 and channel.flood is None:
                raise DualpixError(
                    "basis auto compares bases on each pixel's flood-lit value too: give flood, "
                    "the mean of y₊ + y₋ less twice the dark level"
                )
            result = _solve_channel(run, patterns.shape, channel, settings.block, progress)
            if result.global_weights is not None:
                with one_blas_thread():  # the same bits at any core count
                    weights = shared_weights(
                        result.global_weights, channel.noise, model.seen, camera_shape
                    )
                result = replace(result, global_functions=model.functions, global_weights=weights)
            yield result


def _solve_channel(
    run: Runner, shape: tuple[int, int], channel: Channel, block: int, progress
) -> TransportResult:
    k, n = shape
    measurements, noise, flood = channel
    if measurements.shape[0] != k or noise.shape != measurements.shape[1:]:
        raise DualpixError(
            f"measurements {measurements.shape} and noise {noise.shape} do not match {k} patterns"
        )
    if flood is not None and np.shape(flood) != noise.shape:
        raise DualpixError(f"flood {np.shape(flood)} does not match noise {noise.shape}")
    energy = np.einsum("kr,kr->r", measurements, measurements, dtype=np.float64)
    lit = energy > k * noise**2 * (1.0 + NOISE_SIGMAS * np.sqrt(2.0 / k))
    lit &= energy > 0
    if flood is not None:  # light the ±1 patterns barely see: from many cells, evenly
        lit |= np.abs(flood) * np.sqrt(k) > NOISE_SIGMAS * noise
    pixels = np.flatnonzero(lit)
    tolerances = np.maximum(
        np.sqrt(k) * noise / np.sqrt(np.maximum(energy, 1e-300)), RESIDUAL_FLOOR
    )[pixels]
    rows = np.ascontiguousarray(measurements[:, pixels].T, dtype=np.float32)
    floods = None if flood is None else np.asarray(flood, dtype=np.float64)[pixels]
    noises = np.asarray(noise, dtype=np.float64)[pixels]
    tasks = (
        (
            start,
            rows[start : start + block],
            tolerances[start : start + block],
            None if floods is None else floods[start : start + block],
            noises[start : start + block],
        )
        for start in range(0, len(pixels), block)
    )
    parts: dict = {}
    r = measurements.shape[1]
    iterations = np.zeros(r, dtype=np.int32)
    basis = np.zeros(r, dtype=np.uint8)
    error = np.full(r, np.nan, dtype=np.float32)
    stopped: dict = {}
    weights: np.ndarray | None = None
    done = 0
    for start, output in run(tasks):
        block_pixels = pixels[start : start + len(output.size)]
        present = np.arange(output.cells.shape[1])[None, :] < output.size[:, None]
        parts[start] = (
            np.broadcast_to(block_pixels[:, None], present.shape)[present],
            output.cells[present],
            output.values[present],
        )
        iterations[block_pixels] = output.iterations
        basis[block_pixels] = output.basis
        error[block_pixels] = output.error
        if output.weights.shape[1]:
            if weights is None:
                weights = np.zeros((r, output.weights.shape[1]), dtype=np.float32)
            weights[block_pixels] = output.weights
        for code, count in zip(*np.unique(output.stopped, return_counts=True), strict=True):
            stopped[STOP_REASONS[code]] = stopped.get(STOP_REASONS[code], 0) + int(count)
        done += len(block_pixels)
        if progress is not None:
            progress(done, len(pixels))
    ordered = [parts[start] for start in sorted(parts)]  # the same file whatever order blocks end
    row, column, value = (
        np.concatenate([part[i] for part in ordered] or [np.empty(0, int)]) for i in range(3)
    )
    coefficients = scipy.sparse.csr_matrix((value.astype(np.float32), (row, column)), shape=(r, n))
    return TransportResult(
        coefficients,
        None,
        weights,
        basis,
        error,
        len(pixels),
        int((~lit).sum()),
        iterations,
        stopped,
    )


def _atoms(
    patterns: np.ndarray | HadamardOperator, basis: Basis, products: Products
) -> DenseAtoms | HadamardAtoms:
    """Aᵀ: row j is atom j seen through every pattern. Hadamard rows in the spatial basis are
    never formed (``HadamardAtoms``); otherwise a C-ordered n x k float32 array, the patterns
    analysed in blocks of whole analysis chunks on ``products``' threads (the bits of one call
    on all of them)."""
    if isinstance(patterns, HadamardOperator):
        if basis.name == "identity":
            return HadamardAtoms(patterns)
        patterns = patterns.matrix
    patterns = np.asarray(patterns, dtype=np.float32)
    if basis.name != "identity":
        out = np.empty(patterns.shape, np.float32)
        patterns = products.by_rows(basis.analyze_rows, patterns, out, ANALYSIS_CHUNK)
    return DenseAtoms(np.ascontiguousarray(patterns.T))


def transport_from_scan(
    acquisition, settings: TransportSettings = TransportSettings(), progress=None
) -> list:
    """One :class:`LightTransport` per colour channel of a transport acquisition."""
    from dualpix.reconstruction.transport.light_transport import MIXED, LightTransport

    if acquisition.mode != "transport":
        raise DualpixError(
            f"{acquisition.path}: mode is {acquisition.mode!r}; this reconstructs transport scans"
        )
    positive, negative = acquisition.positive, acquisition.negative
    k = len(positive)
    camera_shape = positive.shape[1:3]
    channels = positive.shape[3] if positive.ndim == 4 else 1
    operator = acquisition_operator(acquisition)  # Hadamard rows: the transform, no k x n
    patterns = operator if isinstance(operator, HadamardOperator) else operator.matrix
    bases = tuple(
        (name, None if name == "identity" else make_basis(name, acquisition.pattern_shape).level)
        for name in settings.bases
    )

    dark = acquisition.dark if acquisition.dark is not None else np.zeros(positive.shape[1:])

    def channel_data() -> Iterator[Channel]:
        for c in range(channels):
            up, down, dark_level = (
                values[..., c] if channels > 1 else values for values in (positive, negative, dark)
            )
            up, down = up.reshape(k, -1), down.reshape(k, -1)
            flood = up.mean(axis=0, dtype=np.float64) + down.mean(axis=0, dtype=np.float64)
            flood -= 2.0 * dark_level.reshape(-1)
            yield Channel(up - down, differential_noise(up, down), flood)

    results = _reconstruct(
        patterns, channel_data(), acquisition.pattern_shape, settings, progress, camera_shape
    )
    shapes = (camera_shape, acquisition.pattern_shape)
    transports = []
    for result in results:
        if len(bases) == 1:
            ((basis, level),) = bases
            named: dict = {"basis": basis, "level": level}
        else:
            named = {"basis": MIXED, "bases": bases, "row_basis": result.basis}
        transports.append(
            LightTransport(
                result.coefficients,
                *shapes,
                **named,
                global_functions=result.global_functions,
                global_weights=result.global_weights,
            )
        )
    return transports
