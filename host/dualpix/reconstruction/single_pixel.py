"""Single-pixel reconstruction: the image x with y₊ − y₋ = S x, from one scan or several.

Every solver also uses what the ±1 rows cannot see: the flood sum y₊ + y₋ of each pattern is
1ᵀx plus twice the dark level, so its mean over all patterns (less twice the dark reading where
one was taken) measures the image's sum to within σ/√k. S comes from the scan's pattern family:
the stored rows for Bernoulli scans, the fast Walsh-Hadamard transform for the Hadamard
families (never a dense k x n matrix). Solvers:

- ``tv`` (default, every family): minimal total variation, non-negative, exact sum
  (``solvers.tv``); quick, which is why it is the default. On the lowest-sequency Hadamard rows
  it is the best solver measured (noise-free and at 60 dB SNR) and takes a fraction of a second
  through the transform.
- ``amp``: denoising AMP with a collaborative (block-matching) filter (``solvers.amp``):
  the best on natural images, textured ones above all, but much slower than TV. Its noise
  model needs random-like rows (Bernoulli, scrambled Hadamard): on ordered Hadamard rows it
  diverges (measured), so it is refused there. On scrambled rows of the grid's own Hadamard
  matrix (orthogonal rows) it runs as D-VAMP (``solvers.vamp``), whose noise model is made for
  them: 2-3 dB above AMP on the same rows at 25 %, within half a dB of it at 2-10 %
  (measured).
- ``linear``: Hadamard families only, the least-squares image (Sᵀy + Σx) / n
  (``solvers.linear``): exact with every row, the low-passed image from the lowest rows, in
  one transform; a quick look, several dB below TV.
- ``romp`` / ``omp``: the paper's greedy pursuits in a wavelet basis (Fig. 7: DB8, k/5 terms),
  stopping once they fit the measurements to their own noise level. ROMP's group cap defaults
  to 1/20 of the budget (about 20 iterations; the paper's 15 is for transport pixels).
- ``fista``: l1 in a wavelet basis with λ from the noise level (``solvers.fista``).

Measurements behind these choices: docs/performance.md ('Single-pixel quality', 'Design
measurements').

Several files are the channel passes of one colour scan (R, G, B); channels measured with the
same patterns are solved jointly (one vectorial TV keeps their edges aligned).

The same scan gives the same image bits at any load and on any number of cores: BLAS runs on
one thread, and the idle cores run fixed blocks of the large products
(``backend.fixed_products``).
"""

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from dualpix.errors import DualpixError
from dualpix.io.acquisition_file import Acquisition
from dualpix.patterns.families import ORDERED
from dualpix.reconstruction.backend import Products, fixed_products
from dualpix.reconstruction.noise import differential_noise
from dualpix.reconstruction.operators import (
    ANALYSIS_CHUNK,
    BASES,
    HadamardOperator,
    LinearOperator,
    PatternOperator,
    acquisition_operator,
    make_basis,
)
from dualpix.reconstruction.solvers import omp, romp
from dualpix.reconstruction.solvers.amp import MAX_ITERATIONS as AMP_MAX_ITERATIONS
from dualpix.reconstruction.solvers.amp import denoising_amp
from dualpix.reconstruction.solvers.collaborative import MIN_SIDE
from dualpix.reconstruction.solvers.fista import fista
from dualpix.reconstruction.solvers.linear import orthogonal_inverse
from dualpix.reconstruction.solvers.steps import bernoulli_norm_bound, orthogonal_rows_norm
from dualpix.reconstruction.solvers.tv import total_variation
from dualpix.reconstruction.solvers.vamp import denoising_vamp

SOLVERS = ("tv", "amp", "fista", "romp", "omp", "linear")
WAVELET_SOLVERS = ("fista", "romp", "omp")
DEFAULT_BASIS = "db8"
TV_NOISE_SHARE = 0.8
"""TV fits to this share of the noise's norm: fitting the whole norm over-smooths (measured:
docs/performance.md, 'Design measurements')"""


@dataclass(frozen=True)
class SinglePixelSettings:
    solver: str = "tv"
    basis: str | None = None
    """romp, omp, fista: the sparsity basis; None means db8"""
    level: int | None = None
    """wavelet decomposition levels; None means the basis' default"""
    sparsity: int | None = None
    """romp, omp: nonzeros allowed; None means k/5 (the paper's Fig. 7)"""
    group_cap: int | None = None
    """romp: atoms per iteration; None means ceil(sparsity / 20)"""
    max_iterations: int | None = None
    tol: float | None = None
    """relative residual ||y − S x|| / ||y|| the solution may leave; None: the scan's noise"""

    def __post_init__(self) -> None:
        if self.solver not in SOLVERS:
            raise DualpixError(f"unknown solver {self.solver!r}; use one of {', '.join(SOLVERS)}")
        if self.basis is not None and self.basis not in BASES:
            raise DualpixError(f"unknown basis {self.basis!r}; use one of {', '.join(BASES)}")
        for name in ("sparsity", "group_cap", "max_iterations", "level"):
            value = getattr(self, name)
            if value is not None and value < 1:
                raise DualpixError(f"--{name.replace('_', '-')} must be at least 1, not {value}")
        if self.solver not in WAVELET_SOLVERS and (self.basis or self.level):
            raise DualpixError(
                "--basis and --level apply to romp, omp and fista; tv and amp use pixels"
            )
        if self.solver not in ("romp", "omp") and self.sparsity is not None:
            raise DualpixError("--sparsity applies to --solver romp and omp only")
        if self.solver != "romp" and self.group_cap is not None:
            raise DualpixError("--group-cap applies to --solver romp only")
        if self.basis == "identity" and self.level is not None:
            raise DualpixError("--level applies to wavelet bases, not --basis identity")
        if self.solver == "amp" and self.tol is not None:
            raise DualpixError("--tol does not apply to amp: it stops at its own noise floor")
        if self.solver == "linear" and (self.tol is not None or self.max_iterations is not None):
            raise DualpixError(
                "--tol and --max-iterations do not apply to --solver linear: it is one product"
            )
        if self.tol is not None and not (0.0 <= self.tol < 1.0):
            raise DualpixError(f"--tol {self.tol} must be in [0, 1)")

    @property
    def wavelet(self) -> str:
        return self.basis or DEFAULT_BASIS


@dataclass(frozen=True)
class SinglePixelResult:
    image: np.ndarray
    """x itself, float32, (h, w) or (h, w, channels), in the units in which y₊ − y₋ = S x"""
    patterns_used: int
    sparsity: int | None
    iterations: list[int]
    stopped: list[str]


@dataclass(frozen=True)
class Channels:
    """What the solvers need from one or more scans taken with the same patterns."""

    patterns: LinearOperator
    """S (k, n), float32 products: the stored ±1 rows (``PatternOperator``), or for the
    Hadamard families the fast transform (``HadamardOperator``)"""
    family: str
    differential: np.ndarray
    """(k, channels) y₊ − y₋"""
    noise: np.ndarray
    """(channels,) σ of each differential value"""
    total: np.ndarray
    """(channels,) Σx: the mean flood sum less twice the dark level"""

    @classmethod
    def from_acquisition(cls, acquisition: Acquisition) -> "Channels":
        return cls.from_acquisitions([acquisition])

    @classmethod
    def from_acquisitions(cls, acquisitions: Sequence[Acquisition]) -> "Channels":
        """Scans taken with the same patterns: their patterns unpacked once, channels side by
        side in the files' order."""
        values = [_channel_values(acquisition) for acquisition in acquisitions]
        y, noise, total = (np.concatenate(parts, axis=-1) for parts in zip(*values, strict=True))
        patterns, family = _pattern_operator(acquisitions[0])
        return cls(patterns, family, y, noise, total)

    @property
    def fast(self) -> bool:
        """S applied by the Walsh-Hadamard transform, never formed."""
        return isinstance(self.patterns, HadamardOperator)

    @property
    def orthogonal(self) -> bool:
        """S Sᵀ = n I: rows of H_n itself (not of a larger H_N a grid is embedded in)."""
        return self.fast and self.patterns.length == self.patterns.shape[1]

    @property
    def norm(self) -> float:
        """||S||, or a bound on it."""
        k, n = self.patterns.shape
        if self.fast:
            return orthogonal_rows_norm(self.patterns.length)
        return bernoulli_norm_bound(k, n)

    def residual_norms(self, tol: float | None, share: float = 1.0) -> np.ndarray:
        """The residual each channel may leave: tol ||y||, or by default ``share`` √k σ (its
        noise's expected norm)."""
        if tol is not None:
            return tol * np.linalg.norm(self.differential, axis=0)
        return share * np.sqrt(len(self.differential)) * self.noise


def reconstruct_single_pixel(
    acquisitions: Acquisition | Sequence[Acquisition],
    settings: SinglePixelSettings = SinglePixelSettings(),
) -> SinglePixelResult:
    """Reconstruct every channel of one scan, or of the channel passes of a colour scan."""
    if isinstance(acquisitions, Acquisition):
        acquisitions = [acquisitions]
    shape = acquisitions[0].pattern_shape
    for acquisition in acquisitions[1:]:
        if acquisition.pattern_shape != shape:
            raise DualpixError(
                f"{acquisition.path}: pattern grid {acquisition.pattern_shape} differs from "
                f"{acquisitions[0].path}'s {shape}; channel passes must share the grid"
            )
    if settings.solver == "amp" and min(shape) < MIN_SIDE:
        raise DualpixError(
            f"--solver amp needs a pattern grid of at least {MIN_SIDE}x{MIN_SIDE}, not "
            f"{shape[1]}x{shape[0]}; use --solver tv"
        )
    groups = _same_patterns(acquisitions)
    with fixed_products() as products:
        return _solve_groups(groups, shape, settings, products)


@dataclass
class _Solved:
    """One group's channels as solved: (h, w, channels) and how each channel ended."""

    image: np.ndarray
    iterations: list[int]
    stopped: list[str]
    sparsity: int | None = None


def _solve_groups(
    groups: list[Channels],
    shape: tuple[int, int],
    settings: SinglePixelSettings,
    products: Products,
) -> SinglePixelResult:
    """Each group of channels by the chosen solver, as one image (BLAS on one thread; the
    large products in fixed blocks on ``products``' threads)."""
    solve = {"tv": _solve_tv, "amp": _solve_amp, "linear": _solve_linear}.get(
        settings.solver, _solve_wavelet
    )
    solved = [solve(channels, shape, settings, products) for channels in groups]
    image = np.concatenate([part.image for part in solved], axis=-1)
    if image.shape[-1] == 1:
        image = image[..., 0]
    patterns = min(channels.patterns.shape[0] for channels in groups)
    return SinglePixelResult(
        image.astype(np.float32),
        patterns,
        solved[-1].sparsity,
        [count for part in solved for count in part.iterations],
        [reason for part in solved for reason in part.stopped],
    )


def _solve_tv(
    channels: Channels, shape: tuple[int, int], settings: SinglePixelSettings, products: Products
):
    """All channels at once: one vectorial TV keeps their edges aligned."""
    solved = total_variation(
        _on_threads(channels.patterns, products),
        channels.differential,
        shape,
        channels.norm,
        channels.total,
        channels.residual_norms(settings.tol, TV_NOISE_SHARE),
        settings.max_iterations or 300,
    )
    count = solved.image.shape[-1]
    return _Solved(solved.image, [solved.iterations] * count, [solved.stopped] * count)


def _solve_amp(
    channels: Channels, shape: tuple[int, int], settings: SinglePixelSettings, products: Products
):
    """Each channel in turn, by D-VAMP on orthogonal scrambled rows, else by D-AMP. BLAS on
    one thread (as for every solver): AMP amplifies the last bits that a threaded sum order
    changes (measured: docs/performance.md, 'Design measurements'); the idle cores run the two
    denoiser calls of an iteration."""
    if channels.family in ORDERED:
        raise DualpixError(
            f"--solver amp needs random-like rows (bernoulli, hadamard-scrambled), not "
            f"{channels.family!r}: its noise model fails on ordered rows; use --solver tv"
        )
    iterations = settings.max_iterations or AMP_MAX_ITERATIONS
    found = []
    for c in range(channels.differential.shape[1]):
        y, total = channels.differential[:, c], float(channels.total[c])
        if channels.family == "hadamard-scrambled" and channels.orthogonal:
            found.append(
                denoising_vamp(
                    channels.patterns,
                    y,
                    shape,
                    total,
                    float(channels.noise[c]),
                    iterations,
                    threads=products.threads,
                )
            )
        else:
            found.append(
                denoising_amp(
                    channels.patterns, y, shape, total, iterations, threads=products.threads
                )
            )
    return _Solved(
        np.stack([f.image for f in found], axis=-1),
        [f.iterations for f in found],
        [f.stopped for f in found],
    )


def _solve_linear(
    channels: Channels, shape: tuple[int, int], settings: SinglePixelSettings, products: Products
):
    """All channels in one product: the least-squares image of Hadamard rows."""
    if not channels.orthogonal:
        raise DualpixError(
            f"--solver linear needs the rows of a Hadamard matrix of the grid's size, not "
            f"{channels.family} rows of {channels.patterns.shape[1]} cells: use --solver tv, "
            "or scan with --pattern-family hadamard on a power-of-two grid"
        )
    image = orthogonal_inverse(channels.patterns, channels.differential, channels.total)
    count = channels.differential.shape[1]
    return _Solved(image.reshape(*shape, count), [1] * count, ["exact"] * count)


def _solve_wavelet(
    channels: Channels, shape: tuple[int, int], settings: SinglePixelSettings, products: Products
):
    """Each channel in turn on one system A, formed once."""
    basis = make_basis(settings.wavelet, shape, settings.level)
    if channels.fast:
        A: np.ndarray | LinearOperator = _SummedSystem(channels.patterns, basis)
    else:
        A = _wavelet_system(channels.patterns.matrix, basis, products)
    allowed = channels.residual_norms(settings.tol)
    images, iterations, stopped, sparsity = [], [], [], None
    for c in range(channels.differential.shape[1]):
        values = np.append(channels.differential[:, c], channels.total[c]).astype(np.float32)
        coefficients, count, reason, sparsity = _wavelet_solve(
            A, values, float(allowed[c]), settings, products, channels
        )
        images.append(basis.adjoint(coefficients).reshape(shape))
        iterations.append(count)
        stopped.append(reason)
    return _Solved(np.stack(images, axis=-1), iterations, stopped, sparsity)


def _same_patterns(acquisitions: Sequence[Acquisition]) -> list[Channels]:
    """Runs of scans with identical (packed) patterns, each run as one set of channels."""
    runs: list[list[Acquisition]] = []
    for acquisition in acquisitions:
        if runs and np.array_equal(runs[-1][0].patterns, acquisition.patterns):
            runs[-1].append(acquisition)
        else:
            runs.append([acquisition])
    return [Channels.from_acquisitions(run) for run in runs]


def _pattern_operator(acquisition: Acquisition) -> tuple[LinearOperator, str]:
    """S for the scan (the transform where the reader found the stored rows to be the
    family's own, else the stored rows) and the family's name (another tool's kind as given)."""
    patterns = acquisition.pattern_set
    family = patterns.family if patterns else str(acquisition.attrs.get("pattern_kind"))
    return acquisition_operator(acquisition), family


class _ThreadedRows(LinearOperator):
    """Stored ±1 rows whose products run in fixed blocks on the idle cores (the same bits on
    any number of them)."""

    def __init__(self, matrix: np.ndarray, products: Products):
        self.matrix = matrix
        self.shape = matrix.shape
        self._matmul = products.matmul

    def forward(self, x: np.ndarray) -> np.ndarray:
        return self._matmul(self.matrix, x)

    def adjoint(self, y: np.ndarray) -> np.ndarray:
        return self._matmul(self.matrix.T, y)


def _on_threads(patterns: LinearOperator, products: Products) -> LinearOperator:
    """Stored rows on ``products``' threads; fast transforms as they are."""
    if isinstance(patterns, PatternOperator):
        return _ThreadedRows(patterns.matrix, products)
    return patterns


def _channel_values(acquisition: Acquisition) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One scan's y₊ − y₋ (k, c), noise σ (c,) and Σx (c,): flood mean less twice the dark."""
    if acquisition.mode != "single-pixel":
        raise DualpixError(
            f"{acquisition.path}: mode is {acquisition.mode!r}; "
            "only single-pixel scans reconstruct to an image"
        )
    y = acquisition.differential()
    if y.ndim > 2:
        raise DualpixError(f"{acquisition.path}: single-pixel halves must be (k,) or (k, c)")
    k = len(y)
    flood = (acquisition.positive.astype(np.float64) + acquisition.negative).reshape(k, -1)
    total = flood.mean(axis=0)
    if acquisition.dark is not None:
        total = total - 2.0 * np.asarray(acquisition.dark, np.float64).reshape(-1)
    noise = differential_noise(acquisition.positive, acquisition.negative).reshape(-1)
    return y.reshape(k, -1), noise, total


class _SummedSystem(LinearOperator):
    """A = [S Ψᵀ; 1ᵀ Ψᵀ] applied through S's fast transform, never formed: the Hadamard
    families' counterpart of ``_wavelet_system``."""

    def __init__(self, patterns: LinearOperator, basis):
        self.patterns = patterns
        self.basis = basis
        k, n = patterns.shape
        self.shape = (k + 1, n)

    def forward(self, x: np.ndarray) -> np.ndarray:
        image = self.basis.adjoint(x)
        return np.concatenate([self.patterns.forward(image), image.sum(axis=0, keepdims=True)])

    def adjoint(self, y: np.ndarray) -> np.ndarray:
        k = self.shape[0] - 1
        return self.basis.forward(self.patterns.adjoint(y[:k]) + y[k])


def _wavelet_system(signs: np.ndarray, basis, products: Products) -> np.ndarray:
    """A = [S Ψᵀ; 1ᵀ Ψᵀ]: the patterns in the basis, and the sum of the image as one more row.

    The sum's row is weighted like the pattern rows: weighting it √k (its noise is σ/√k)
    gains nothing for ROMP and costs FISTA quality, its step shrinking with the row's norm
    (measured: docs/performance.md, 'Design measurements'). Formed in place: at 128x128 and
    100 % it is 1 GiB. In blocks of whole analysis chunks on ``products``' threads: the bits
    of one call on all patterns, whatever the thread count.
    """
    k, n = signs.shape
    A = np.empty((k + 1, n), np.float32)
    products.by_rows(basis.analyze_rows, signs, A[:k], ANALYSIS_CHUNK)
    basis.analyze_rows(np.ones((1, n), np.float32), out=A[k:])
    return A


def _wavelet_solve(
    A: np.ndarray | LinearOperator,
    values: np.ndarray,
    allowed: float,
    settings: SinglePixelSettings,
    products: Products,
    channels: Channels,
):
    """One channel's coefficients from ``values`` = [y; Σx], leaving a residual of ``allowed``."""
    k, n = A.shape[0] - 1, A.shape[1]
    if settings.solver == "fista":
        if not isinstance(A, np.ndarray):
            # the sum's row has norm √n; beside rows of H_n (not the all-ones one) it is
            # orthogonal to them all, so ||A||² is n itself
            extra = 0.0 if channels.orthogonal else float(n)
            operator, lipschitz = A, channels.norm**2 + extra
        else:
            extra = float(A[k] @ A[k])
            operator, lipschitz = _ThreadedRows(A, products), channels.norm**2 + extra
        solved = fista(
            operator.forward,
            operator.adjoint,
            lipschitz,
            values,
            allowed / np.sqrt(k),
            settings.max_iterations or 500,
        )
        return solved.coefficients, solved.iterations, solved.stopped, None
    sparsity = settings.sparsity or max(1, k // 5)
    tol = min(allowed / max(np.linalg.norm(values), 1e-300), 0.999)
    if settings.solver == "romp":
        group_cap = settings.group_cap or -(-sparsity // 20)
        solved = romp(A, values, sparsity, group_cap, settings.max_iterations, tol, products.matmul)
    else:
        solved = omp(A, values, sparsity, settings.max_iterations, tol, products.matmul)
    return solved.coefficients, solved.iterations, solved.stopped, sparsity
