"""A simulated projector-camera scene whose light transport T is known exactly.

T maps light per projector cell (pattern pixel) to camera pixel values, C = T L (paper Eq. 7):
rows are camera pixels and columns pattern-grid cells, both row-major. It is the sum of a
direct term, held as a sparse matrix, and a diffuse interreflection term held in factored form
P M Q (M = F for one bounce, M = (I - F D)^-1 F for every bounce), so nothing r x n is ever
dense; light scattered under the surfaces (subsurface) is a sparse cell-side blur S, T = (T_direct
+ P M Q) S. See docs/simulator.md for the model.
"""

from dataclasses import dataclass
from types import EllipsisType

import numpy as np
from scipy import sparse
from threadpoolctl import threadpool_limits

from dualpix_sim.planes import Pinhole, Rectangle

SCENES = ("card", "table", "corner")
SUBSAMPLES = 4
"""sub-samples per side of a camera pixel"""
TRUNCATION = 2.5
"""defocus kernel radius in standard deviations; keeps rows sparse"""
PATCH = 0.1
"""side of an interreflection patch, in scene units (the card is 1.2 wide)"""
TEXT = ("DUAL PHOTO", "SEN DARABI", "2009")
INTERREFLECTION = 1.5
"""default strength: 1.5 x the single bounce, about 8 % of the card's direct light (1: 5 %)"""
STRENGTHS = {"card": INTERREFLECTION, "table": INTERREFLECTION, "corner": 1.0}
"""each scene's default strength: the corner's bounces are physical (1), the card's exaggerated"""
CORNER = (1.6, 1.2, 1.6)
"""the corner's width (x), height (y) and depth (z): walls 1.6 x 1.2 and a 1.6 x 1.6 floor"""
CORNER_TEXEL = 0.005
"""side of a wall texel, in scene units"""
POSTER_TEXELS = 128
"""a poster's side in texels (0.64 in scene units)"""
SUBSURFACE_SIGMA = 2.0
"""default reach of subsurface scattering: a Gaussian's standard deviation, in cells"""
SUBSURFACE_REACH = 4.0
"""the longest subsurface sigma accepted, in cells: a short-range blur stays sparse"""


Shapes = tuple[tuple[int, int], tuple[int, int]]
"""the camera's and the projector's (rows, cols)"""
Rig = tuple[Pinhole, Pinhole, tuple[Rectangle, ...], float]
"""a scene's camera, projector, surfaces and reference distance d₀"""


@dataclass(frozen=True)
class ProjectorView:
    """Ground truth per pattern-grid cell: what the projector lights, for checking dual images.

    ``surface``: index into the scene's surfaces of what the cell's centre ray hits first (-1:
    nothing); ``albedo``: that surface's albedo averaged over the cell (0 where nothing);
    ``camera_xy``: where the camera sees the centre hit, in camera image coordinates (NaN where
    nothing).
    """

    surface: np.ndarray
    albedo: np.ndarray
    camera_xy: np.ndarray


class TransportScene:
    """Planes seen by a camera and lit by a projector, with their transport built at once.

    Light is in "cell units": a cell at 1 puts irradiance 1 (summed over its defocus blur) on a
    surface facing the projector at distance ``reference``, so a flood-lit camera pixel reads
    its albedo times the relative irradiance, direct plus interreflected.
    """

    def __init__(
        self,
        camera: Pinhole,
        projector: Pinhole,
        surfaces: tuple[Rectangle, ...],
        blur: float,
        interreflection: float | None,
        reference: float,
        every_bounce: bool = False,
        subsurface: tuple[float, float] | None = None,
    ):
        """``every_bounce``: keep all diffuse bounces, not only the first; ``subsurface``:
        (share, sigma in cells) of the light that leaves a surface away from where it entered."""
        self.camera = camera
        self.projector = projector
        self.surfaces = surfaces
        self.blur = blur
        self.reference = reference
        self.camera_shape = camera.shape
        self.projector_shape = projector.shape
        self.channels = surfaces[0].albedo.shape[2]
        centres = _pixel_centres(projector.shape)
        self._cell_surface, self._cell_st = projector.first_hits(surfaces, centres)
        bounce = bool(interreflection) and len(surfaces) > 1
        self.direct, spread = self._direct_and_spread(bounce)
        self.interreflection = None
        if bounce:
            factors = self._form_factors(interreflection)
            transfers = [factors] * self.channels
            if every_bounce:
                transfers = [self._all_bounces(factors, albedo) for albedo in self._patch_albedo()]
            self.interreflection = [
                (p, m, q) for p, m, q in zip(spread, transfers, self._gather(), strict=True)
            ]
        self.subsurface_share = subsurface[0] if subsurface else 0.0
        self.subsurface = self._scattering(*subsurface) if self.subsurface_share else None

    def render(self, cells: np.ndarray, channel: int = 0) -> np.ndarray:
        """Camera values T l for light ``cells`` per projector cell, (n,) or (n, B)."""
        cells = self._check(cells, self.direct[channel].shape[1], "cells")
        if self.subsurface is not None:
            cells = self.subsurface @ cells
        out = self.direct[channel] @ cells
        if self.interreflection is not None:
            p, f, q = self.interreflection[channel]
            out += p @ (f @ (q @ cells))
        return out

    def dual(self, camera_light: np.ndarray | None = None, channel: int = 0) -> np.ndarray:
        """The dual image Tᵀ c per projector cell; by default the camera floods the scene."""
        rows = self.direct[channel].shape[0]
        light = np.ones(rows) if camera_light is None else camera_light
        light = self._check(light, rows, "camera_light")
        out = self.direct[channel].T @ light
        if self.interreflection is not None:
            p, f, q = self.interreflection[channel]
            out += q.T @ (f.T @ (p.T @ light))
        if self.subsurface is not None:
            out = self.subsurface.T @ out
        return out

    def rows(self, pixels: np.ndarray, channel: int = 0) -> np.ndarray:
        """Dense rows of T, interreflection included, for a few camera pixels."""
        pixels = np.asarray(pixels, dtype=np.int64)
        out = self.direct[channel][pixels].toarray().astype(np.float64)
        if self.interreflection is not None:
            p, f, q = self.interreflection[channel]
            out += (q.T @ (p[pixels] @ f).T).T
        if self.subsurface is not None:
            out = (self.subsurface.T @ out.T).T
        return out

    def global_share(self, channel: int = 0) -> np.ndarray:
        """Per camera pixel, the share of its flood light (T 1) that is global: everything but
        the unscattered direct part (1 - share) T_direct 1; NaN where T 1 is 0."""
        flood = np.ones(self.direct[channel].shape[1])
        total = self.render(flood, channel)
        direct = (1 - self.subsurface_share) * (self.direct[channel] @ flood)
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(total > 0, 1 - direct / total, np.nan)

    def lit_pixels(self, channel: int = 0) -> np.ndarray:
        """Camera pixels whose row of T has a nonzero (every term is nonnegative; subsurface
        scattering keeps a surface's light on that surface, so it lights no new pixel)."""
        lit = self.direct[channel].getnnz(axis=1) > 0
        if self.interreflection is not None:
            p, f, q = self.interreflection[channel]
            emitting = q.getnnz(axis=1) > 0
            receiving = (f[:, emitting] > 0).any(axis=1)
            lit |= p[:, receiving].getnnz(axis=1) > 0
        return np.flatnonzero(lit)

    def projector_view(self, channel: int = 0) -> ProjectorView:
        """What each cell lights, from the geometry alone (never from T)."""
        h, w = self.projector_shape
        albedo = np.zeros(h * w)
        for dy, dx in _offsets():
            label, st = self.projector.first_hits(self.surfaces, _pixel_centres((h, w), dx, dy))
            for index, surface in enumerate(self.surfaces):
                on = label == index
                albedo[on] += surface.albedo_at(st[on])[:, channel] / SUBSAMPLES**2
        camera_xy = np.full((h * w, 2), np.nan)
        for index, surface in enumerate(self.surfaces):
            on = self._cell_surface == index
            camera_xy[on] = self.camera.project(surface.point(self._cell_st[on]))[0]
        return ProjectorView(self._cell_surface.copy(), albedo, camera_xy)

    def _direct_and_spread(
        self, bounce: bool
    ) -> tuple[list[sparse.csr_matrix], list[sparse.csr_matrix] | None]:
        """T_direct per channel, and P per channel (camera pixels from patch irradiance)."""
        rows, cols = self.camera_shape
        h, w = self.projector_shape
        r, n = rows * cols, h * w
        radius = max(TRUNCATION * self.blur, 1.0)
        direct = [sparse.csr_matrix((r, n), dtype=np.float32) for _ in range(self.channels)]
        spread_parts = []
        for dy, dx in _offsets():
            label, st = self.camera.first_hits(self.surfaces, _pixel_centres((rows, cols), dx, dy))
            pixel = np.flatnonzero(label >= 0)
            label, st = label[pixel], st[pixel]
            albedo = np.empty((len(pixel), self.channels))
            points = np.empty((len(pixel), 3))
            irradiance = np.empty(len(pixel))
            for index, surface in enumerate(self.surfaces):
                on = label == index
                albedo[on] = surface.albedo_at(st[on]) / SUBSAMPLES**2
                points[on] = surface.point(st[on])
                irradiance[on] = self._irradiance(points[on], surface.normal)
            if bounce:
                spread_parts.append((pixel, *self._nodes(label, st), albedo))
            xy = self.projector.project(points)[0]
            near = np.all((xy >= -radius) & (xy <= np.array([w, h]) + radius), axis=1)
            cells, weights = self._splat(xy[near], label[near], radius, self.blur)
            weights *= irradiance[near, None]
            keep = weights > 0
            indptr = np.zeros(r + 1, dtype=np.int64)
            indptr[pixel[near] + 1] = keep.sum(axis=1)
            indptr = np.cumsum(indptr)
            for channel in range(self.channels):
                data = (weights * albedo[near, channel : channel + 1])[keep].astype(np.float32)
                part = sparse.csr_matrix((data, cells[keep], indptr), shape=(r, n))
                direct[channel] = direct[channel] + part
        for matrix in direct:
            matrix.eliminate_zeros()
        if not bounce:
            return direct, None
        return direct, self._spread(spread_parts, r)

    def _splat(
        self, xy: np.ndarray, label: np.ndarray, radius: float, sigma: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """Cells and weights (N, window) of Gaussian kernels at projector positions ``xy``.

        A kernel (the defocus, or subsurface scattering) is a Gaussian of ``sigma`` cells
        truncated at ``radius`` (at least 1 cell, so the cell under the point is always in),
        normalised over all cells before those whose centre ray meets another surface first are
        dropped (shadows, edges): a point gets its flood irradiance away from edges and less
        near them. ``xy`` must lie within ``radius`` of the grid.
        Window order is row-major, so a kernel's cell indices rise.
        """
        h, w = self.projector_shape
        offsets = np.arange(np.ceil(-0.5 - radius), np.ceil(0.5 + radius), dtype=np.int32)
        pad = int(np.ceil(2 * radius + 2))
        labels = np.pad(self._cell_surface.reshape(h, w), pad, constant_values=-1).ravel()
        base = np.floor(xy).astype(np.int32)
        u = base[:, :1] + offsets
        v = base[:, 1:] + offsets
        du2 = ((u + 0.5 - xy[:, :1]) ** 2).astype(np.float32)
        dv2 = ((v + 0.5 - xy[:, 1:]) ** 2).astype(np.float32)
        spread = 2 * max(sigma, 1e-6) ** 2
        gu = np.exp(-(du2 - du2.min(axis=1, keepdims=True)) / spread)
        gv = np.exp(-(dv2 - dv2.min(axis=1, keepdims=True)) / spread)
        weights = gv[:, :, None] * gu[:, None, :]
        weights[dv2[:, :, None] + du2[:, None, :] > radius**2] = 0
        weights /= weights.sum(axis=(1, 2), keepdims=True)
        padded = (v + pad)[:, :, None] * (w + 2 * pad) + (u + pad)[:, None, :]
        weights[labels[padded] != label[:, None, None]] = 0
        cells = v[:, :, None] * w + u[:, None, :]
        count = len(xy)
        return cells.reshape(count, -1), weights.reshape(count, -1)

    def _irradiance(self, points: np.ndarray, normal: np.ndarray) -> np.ndarray:
        """Flood irradiance relative to a facing surface at ``reference``: cos θ (d₀/d)² / cos³ α.

        Every cell carries the same flux; off axis a cell's solid angle shrinks as cos³ α.
        """
        towards = self.projector.position - points
        distance = np.sqrt(_dot(towards, towards))
        incidence = np.maximum(_dot(towards, normal) / distance, 0.0)
        off_axis = -_dot(towards, self.projector.rotation[2]) / distance
        return incidence * (self.reference / distance) ** 2 / off_axis**3

    def _patch_grids(self) -> list[tuple[int, int, int]]:
        """(rows, cols, first node) of each surface's patch grid, patches about PATCH wide."""
        grids, first = [], 0
        for surface in self.surfaces:
            rows = max(2, round(np.linalg.norm(surface.down) / PATCH))
            cols = max(2, round(np.linalg.norm(surface.across) / PATCH))
            grids.append((rows, cols, first))
            first += rows * cols
        return grids

    def _nodes(self, label: np.ndarray, st: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The 4 patch centres around each point (N, 4) and their bilinear weights (N, 4)."""
        nodes = np.empty((len(label), 4), dtype=np.int64)
        weights = np.empty((len(label), 4))
        for index, (rows, cols, first) in enumerate(self._patch_grids()):
            on = label == index
            gu = st[on, 0] * cols - 0.5
            gv = st[on, 1] * rows - 0.5
            u0 = np.clip(np.floor(gu), 0, cols - 2).astype(np.int64)
            v0 = np.clip(np.floor(gv), 0, rows - 2).astype(np.int64)
            fu = np.clip(gu - u0, 0, 1)[:, None]
            fv = np.clip(gv - v0, 0, 1)[:, None]
            corner = first + v0 * cols + u0
            nodes[on] = corner[:, None] + [0, 1, cols, cols + 1]
            weights[on] = np.hstack([(1 - fv) * (1 - fu), (1 - fv) * fu, fv * (1 - fu), fv * fu])
        return nodes, weights

    def _spread(self, parts: list[tuple[np.ndarray, ...]], r: int) -> list[sparse.csr_matrix]:
        """P per channel: camera pixel i reads albedo times the irradiance at its patches."""
        a = sum(rows * cols for rows, cols, _ in self._patch_grids())
        pixel = np.concatenate([np.repeat(p, 4) for p, _, _, _ in parts])
        node = np.concatenate([nodes.ravel() for _, nodes, _, _ in parts])
        spread = []
        for channel in range(self.channels):
            value = np.concatenate([(w * b[:, channel, None]).ravel() for _, _, w, b in parts])
            matrix = sparse.coo_matrix((value, (pixel, node)), shape=(r, a)).tocsr()
            matrix.eliminate_zeros()
            spread.append(matrix.astype(np.float32))
        return spread

    def _gather(self) -> list[sparse.csr_matrix]:
        """Q per channel: patch exitance from the cells whose centre rays land near each patch.

        A cell's flux is (d₀ / f)² in cell units; its surface reflects albedo times that, shared
        bilinearly among the 4 nearest patch centres and spread over a patch's area. The
        defocus blur is left out at this coarse scale.
        """
        h, w = self.projector_shape
        grids = self._patch_grids()
        a = sum(rows * cols for rows, cols, _ in grids)
        flux = (self.reference / self.projector.focal) ** 2
        cell = np.flatnonzero(self._cell_surface >= 0)
        label, st = self._cell_surface[cell], self._cell_st[cell]
        nodes, shares = self._nodes(label, st)
        value = np.empty((len(cell), self.channels))
        for index, (surface, (rows, cols, _)) in enumerate(zip(self.surfaces, grids, strict=True)):
            on = label == index
            value[on] = surface.albedo_at(st[on]) * flux / (surface.area / (rows * cols))
        columns = np.repeat(cell, 4)
        gather = []
        for channel in range(self.channels):
            data = (shares * value[:, channel, None]).ravel().astype(np.float32)
            matrix = sparse.csr_matrix((data, (nodes.ravel(), columns)), shape=(a, h * w))
            matrix.eliminate_zeros()
            gather.append(matrix)
        return gather

    def _form_factors(self, strength: float) -> np.ndarray:
        """F (a x a): irradiance at each patch centre per unit exitance of each other patch.

        Point-to-disc form factor cos θ cos θ' A / (π d² + A), which stays below 1 where the
        card stands on the table; patches of one plane never see each other.
        """
        centres, normals, areas, owner = [], [], [], []
        for index, (surface, (rows, cols, _)) in enumerate(
            zip(self.surfaces, self._patch_grids(), strict=True)
        ):
            centres.append(surface.point(_pixel_centres((rows, cols)) / [cols, rows]))
            normals.append(np.broadcast_to(surface.normal, (rows * cols, 3)))
            areas.append(np.full(rows * cols, surface.area / (rows * cols)))
            owner.append(np.full(rows * cols, index))
        centres, normals = np.vstack(centres), np.vstack(normals)
        areas, owner = np.concatenate(areas), np.concatenate(owner)
        between = centres[None, :, :] - centres[:, None, :]
        distance2 = np.einsum("ijk,ijk->ij", between, between)
        other = owner[:, None] != owner[None, :]
        distance = np.sqrt(np.where(other, distance2, 1.0))
        receive = np.maximum(np.einsum("ijk,ik->ij", between, normals) / distance, 0.0)
        emit = np.maximum(-np.einsum("ijk,jk->ij", between, normals) / distance, 0.0)
        factors = strength * receive * emit * areas / (np.pi * distance2 + areas)
        return np.where(other, factors, 0.0).astype(np.float32)

    def _patch_albedo(self) -> list[np.ndarray]:
        """Each patch's mean albedo (a,) per channel, from SUBSAMPLES² points: the share of the
        irradiance a patch gets that it sends on to the next bounce."""
        means = []
        for surface, (rows, cols, _) in zip(self.surfaces, self._patch_grids(), strict=True):
            points = [_pixel_centres((rows, cols), dx, dy) / [cols, rows] for dy, dx in _offsets()]
            means.append(sum(surface.albedo_at(st) for st in points) / len(points))
        return list(np.vstack(means).T)

    @staticmethod
    def _all_bounces(factors: np.ndarray, albedo: np.ndarray) -> np.ndarray:
        """M = (I - F D)⁻¹ F (a x a): patch irradiance after every bounce per unit exitance.

        F D (D = diag of patch albedo) is one bounce from irradiance to irradiance; the sum of
        its powers converges when its spectral radius is below 1, as it is for albedos below 1
        and form factors that sum to at most 1. One BLAS thread keeps the bits the same on any
        machine.
        """
        one = factors.astype(np.float64)
        loop = one * albedo
        with threadpool_limits(1, user_api="blas"):
            if not _dies_out(loop):
                raise ValueError("interreflection is too strong: the bounces would never die out")
            return np.linalg.solve(np.eye(len(one)) - loop, one).astype(np.float32)

    def _scattering(self, share: float, sigma: float) -> sparse.csr_matrix:
        """S = (1 - share) I + share K (n x n, sparse): the light entering at a cell leaves
        through the cells around it, K a Gaussian of ``sigma`` cells kept to the cells of the same
        surface. Each of K's columns sums to 1, so the light is moved, never made or lost."""
        h, w = self.projector_shape
        n = h * w
        lit = np.flatnonzero(self._cell_surface >= 0)
        radius = max(TRUNCATION * sigma, 1.0)
        centres = _pixel_centres((h, w))[lit]
        cells, weights = self._splat(centres, self._cell_surface[lit], radius, sigma)
        weights /= weights.sum(axis=1, keepdims=True)
        keep = weights > 0
        entering = np.repeat(lit, keep.sum(axis=1))
        spread = sparse.csr_matrix((share * weights[keep], (cells[keep], entering)), shape=(n, n))
        kept = sparse.identity(n, format="csr") * (1 - share)
        return (spread + kept).tocsr().astype(np.float32)

    @staticmethod
    def _check(values: np.ndarray, length: int, name: str) -> np.ndarray:
        values = np.asarray(values, dtype=np.float64)
        if values.ndim not in (1, 2) or values.shape[0] != length:
            raise ValueError(f"{name} must have shape ({length},) or ({length}, B)")
        return values


def make_scene(
    name: str = "card",
    camera_shape: tuple[int, int] = (128, 128),
    projector_shape: tuple[int, int] = (128, 128),
    blur: float = 1.0,
    interreflection: float | EllipsisType | None = ...,
    colour: bool = False,
    seed: int = 0,
    subsurface: float = 0.0,
    subsurface_sigma: float = SUBSURFACE_SIGMA,
) -> TransportScene:
    """A scene by name, its transport built; deterministic in every argument.

    ``card``: a card printed with text stands leaning on a textured table, facing the projector
    while the camera sees it at about 82° from its normal, as in the paper's Fig. 3; the lit
    table bounces light onto it and back once (Fig. 6). ``table``: the same rig without the
    card (direct light only). ``corner``: two walls and a floor meeting in a concave corner,
    with posters on the walls, where every bounce between them is kept (20-40 % of the light).
    ``blur`` is the defocus standard deviation in cells; ``interreflection`` scales the form
    factors (0 or None: off; left out: the scene's STRENGTHS); ``subsurface`` is the share of
    the light that leaves a surface a Gaussian of ``subsurface_sigma`` cells away from where it
    entered (0: none); ``seed`` jitters the views and the textures.
    """
    if name not in SCENES:
        raise ValueError(f"scene {name!r} is unknown; use one of {', '.join(SCENES)}")
    for label, shape in (("camera_shape", camera_shape), ("projector_shape", projector_shape)):
        if len(shape) != 2 or min(shape) < 4:
            raise ValueError(f"{label} must be two sizes of at least 4, not {shape!r}")
    camera_shape = (int(camera_shape[0]), int(camera_shape[1]))
    projector_shape = (int(projector_shape[0]), int(projector_shape[1]))
    if interreflection is ...:
        interreflection = STRENGTHS[name]
    if not blur >= 0 or not (interreflection is None or interreflection >= 0):
        raise ValueError("blur and interreflection must be >= 0")
    if not 0 <= subsurface <= 1 or not 0 < subsurface_sigma <= SUBSURFACE_REACH:
        raise ValueError(
            f"subsurface must be a share in [0, 1] and subsurface_sigma in (0, "
            f"{SUBSURFACE_REACH:g}] cells, not {subsurface!r} and {subsurface_sigma!r}"
        )
    rng = np.random.default_rng(seed)
    shapes = (camera_shape, projector_shape)
    if name == "corner":
        camera, projector, surfaces, distance = _corner_rig(rng, colour, shapes)
    else:
        camera, projector, surfaces, distance = _card_rig(rng, colour, shapes, name == "card")
    return TransportScene(
        camera,
        projector,
        surfaces,
        blur,
        interreflection,
        distance,
        every_bounce=name == "corner",
        subsurface=(float(subsurface), float(subsurface_sigma)) if subsurface else None,
    )


def _card_rig(rng: np.random.Generator, colour: bool, shapes: Shapes, with_card: bool) -> Rig:
    """The card (or, without it, the bare table) rig."""
    camera_shape, projector_shape = shapes
    lean, bearing, rise = np.radians(np.array([15, 82, 9]) + rng.uniform(-1.5, 1.5, 3))
    card = _card(lean, colour)
    table = _table(rng, colour)
    centre = card.point(np.array([[0.5, 0.5]]))[0]
    corners = card.point(np.array([[0, 0], [1, 0], [0, 1], [1, 1.0]]))
    distance = 3.0
    projector = Pinhole.framing(
        centre + distance * card.normal,
        np.vstack([corners, [[-0.45, 0, 1], [0.45, 0, 1]]]),
        projector_shape,
    )
    upwards = np.cross(card.normal, [1.0, 0, 0])
    side = np.cos(rise) * np.array([1.0, 0, 0]) + np.sin(rise) * upwards
    sight = np.sin(bearing) * side + np.cos(bearing) * card.normal
    camera = Pinhole.framing(
        centre + 3.2 * sight,
        np.vstack([corners, [[-0.45, 0, 0.8], [0.45, 0, 0.8]]]),
        camera_shape,
    )
    surfaces = (table, card) if with_card else (table,)
    return camera, projector, surfaces, distance


def _corner_rig(rng: np.random.Generator, colour: bool, shapes: Shapes) -> Rig:
    """Two walls and a floor meeting at the origin, seen into the corner by both views.

    The projector looks in along the corner's diagonal, 3.2 from the middle of the box the
    surfaces span; the camera stands beside it, 25° further round and 10° lower (each jittered
    by up to ±1.5° by the seed), so both see every surface from the front.
    """
    camera_shape, projector_shape = shapes
    width, height, depth = CORNER
    surfaces = _corner_surfaces(rng, colour)
    box = np.array(
        [[x, y, z] for x in (0, width) for y in (0, height) for z in (0, depth)], dtype=float
    )[:-1]
    middle = box.mean(axis=0)
    distance = 3.2
    projector = Pinhole.framing(middle + distance * _bearing(45, 30), box, projector_shape)
    turn, rise = np.array([70, 20]) + rng.uniform(-1.5, 1.5, 2)
    camera = Pinhole.framing(middle + 3.4 * _bearing(turn, rise), box, camera_shape)
    return camera, projector, surfaces, distance


def _bearing(turn: float, rise: float) -> np.ndarray:
    """A unit vector ``turn`` degrees round from +z towards +x and ``rise`` degrees up."""
    turn, rise = np.radians([turn, rise])
    return np.array([np.sin(turn) * np.cos(rise), np.sin(rise), np.cos(turn) * np.cos(rise)])


def _corner_surfaces(rng: np.random.Generator, colour: bool) -> tuple[Rectangle, ...]:
    """The back wall (z = 0) with PyWavelets' ``camera`` as a poster, the side wall (x = 0)
    with its ``aero``, and a floor (y = 0) textured with a window of its ``ascent``."""
    import pywt.data

    width, height, depth = CORNER
    tint = np.array([0.9, 0.87, 0.8]) if colour else np.array([0.85])
    texels = round(height / CORNER_TEXEL), round(width / CORNER_TEXEL)
    back = _poster(pywt.data.camera(), texels, (40, 170), tint, [0.9, 0.9, 1.0], colour)
    texels = round(height / CORNER_TEXEL), round(depth / CORNER_TEXEL)
    side = _poster(pywt.data.aero(), texels, (50, 40), tint, [1.0, 0.9, 0.7], colour)
    image = np.asarray(pywt.data.ascent(), dtype=np.float64) / 255.0
    v, u = rng.integers(0, 513 - 400, 2)
    grey = 0.35 + 0.6 * image[v : v + 400, u : u + 400, None]
    floor = (grey * np.array([1.0, 0.8, 0.6] if colour else [1.0])).astype(np.float32)
    return (
        Rectangle(
            "back wall",
            np.array([0, height, 0.0]),
            np.array([width, 0, 0.0]),
            np.array([0, -height, 0.0]),
            back,
        ),
        Rectangle(
            "side wall",
            np.array([0, height, depth]),
            np.array([0, 0, -depth]),
            np.array([0, -height, 0.0]),
            side,
        ),
        Rectangle("floor", np.zeros(3), np.array([width, 0, 0.0]), np.array([0, 0, depth]), floor),
    )


def _poster(
    image: np.ndarray,
    texels: tuple[int, int],
    at: tuple[int, int],
    plaster: np.ndarray,
    tint: list[float],
    colour: bool,
) -> np.ndarray:
    """A plaster wall texture (rows, cols, channels) with ``image`` printed on it as a
    POSTER_TEXELS-square poster whose top-left texel is ``at``."""
    rows, cols = texels
    wall = np.broadcast_to(plaster, (rows, cols, len(plaster))).copy()
    step = image.shape[0] // POSTER_TEXELS
    small = image[: step * POSTER_TEXELS, : step * POSTER_TEXELS].astype(np.float64) / 255.0
    small = small.reshape(POSTER_TEXELS, step, POSTER_TEXELS, step).mean(axis=(1, 3))
    grey = 0.1 + 0.8 * small[:, :, None]
    top, left = at
    wall[top : top + POSTER_TEXELS, left : left + POSTER_TEXELS] = grey * (
        np.array(tint) if colour else 1.0
    )
    return wall.astype(np.float32)


def _card(lean: float, colour: bool) -> Rectangle:
    """A 1.2 x 0.7 card standing on the table at z = 0, leaning back, printed with TEXT."""
    from PIL import Image, ImageDraw, ImageFont

    font = ImageFont.load_default_imagefont()
    picture = Image.new("L", (72, 42))
    draw = ImageDraw.Draw(picture)
    for line, text in enumerate(TEXT):
        draw.text(((72 - font.getbbox(text)[2]) // 2, 3 + 13 * line), text, fill=255, font=font)
    ink = np.asarray(picture)[:, :, None] > 127
    paper, printed = ([0.9, 0.88, 0.8], [0.1, 0.12, 0.4]) if colour else ([0.85], [0.08])
    albedo = np.where(ink, np.array(printed), np.array(paper)).astype(np.float32)
    height = 0.7
    top = np.array([-0.6, height * np.cos(lean), -height * np.sin(lean)])
    down = np.array([0, -height * np.cos(lean), height * np.sin(lean)])
    return Rectangle("card", top, np.array([1.2, 0, 0]), down, albedo)


def _table(rng: np.random.Generator, colour: bool) -> Rectangle:
    """A 2.4 x 2.0 table top at y = 0, textured with a window of PyWavelets' ``ascent``."""
    import pywt.data

    image = np.asarray(pywt.data.ascent(), dtype=np.float64) / 255.0
    rows = round(image.shape[1] * 2.0 / 2.4)
    start = int(rng.integers(0, image.shape[0] - rows + 1))
    grey = 0.35 + 0.6 * image[start : start + rows, :, None]
    albedo = (grey * np.array([1.0, 0.8, 0.6] if colour else [1.0])).astype(np.float32)
    origin = np.array([-1.2, 0, -0.6])
    return Rectangle("table", origin, np.array([2.4, 0, 0]), np.array([0, 0, 2.0]), albedo)


def _dies_out(loop: np.ndarray, steps: int = 1000) -> bool:
    """Whether the nonnegative ``loop``'s spectral radius is below 1, so its powers sum.

    For any positive x, min (A x / x) <= radius <= max (A x / x) (Collatz-Wielandt); power
    iteration tightens both bounds until one of them decides.
    """
    x = np.ones(len(loop))
    for _ in range(steps):
        y = loop @ x
        if (y < x).all():
            return True
        if (y >= x).all():
            return False
        x = np.maximum(y / y.max(), 1e-12)
    return False


def _offsets() -> list[tuple[float, float]]:
    """The sub-sample positions (dy, dx) within a pixel or cell."""
    steps = (np.arange(SUBSAMPLES) + 0.5) / SUBSAMPLES
    return [(dy, dx) for dy in steps for dx in steps]


def _pixel_centres(shape: tuple[int, int], dx: float = 0.5, dy: float = 0.5) -> np.ndarray:
    """Image coordinates (N, 2) of one point per pixel, row-major, at (dx, dy) within it."""
    rows, cols = shape
    y, x = np.divmod(np.arange(rows * cols), cols)
    return np.column_stack([x + dx, y + dy])


def _dot(vectors: np.ndarray, other: np.ndarray) -> np.ndarray:
    """Row-wise dot products of (N, 3) vectors with (3,) or (N, 3), without BLAS threads."""
    return np.einsum("ij,ij->i", vectors, np.broadcast_to(other, vectors.shape))
