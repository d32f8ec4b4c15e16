"""Irradiance volume on a linear lighting basis: probes on a grid gather the relit env map along
directions traced offline, keep the SH order-2 projection of their incident radiance, and are
interpolated trilinearly at points.

References: G. Greger, P. Shirley, P. M. Hubbard and D. P. Greenberg, "The irradiance volume",
IEEE CG&A 1998 — irradiance stored at grid points and interpolated; T. Jensen et al., GRAPP 2006
— the volume fed by the relit env map; R. Ramamoorthi and P. Hanrahan, "An efficient
representation for irradiance environment maps", SIGGRAPH 2001 — each probe's real SH ``L_lm``
``(9, 3)``, ``E(n) = Σ Â_l L_lm Y_lm(n)`` (:func:`ibl_dr.core.envmap.sh9_irradiance`).

Gather (:class:`ProbeLayout`): ``M`` spherical-Fibonacci directions ``ω_j`` (weights ``4π/M``)
per probe, each an index into a per-frame source vector ``[relit texels | sky texels | surface
means]``, and ``L_lm(probe) = 4π/M · Σ_j Y_lm(ω_j) · source[idx_j]``. Only secondary light goes
into the probes; the direct sun is the renderer's own term. Linear basis (ours): the probes are
``A·Pa + B(l)·Pd`` per channel, gathered when the sun moves, so a frame's update is
``O(probes)`` (:meth:`IrradianceVolume.update`); the paper's relight-then-re-gather path is
:meth:`IrradianceVolume.regather`. Probes inside geometry are flagged and never read. The rules
and the numbers: docs/PERFRAME.md §3–4.

Units: positions in metres (world frame, docs/CONVENTIONS.md); coefficients in radiance units
(the capture's); irradiance in the capture's unit · sr.
"""

from __future__ import annotations

import functools
import logging
from dataclasses import dataclass

import numpy as np

from ibl_dr.core.envmap import sh9_basis, sh9_irradiance
from ibl_dr.lighting.relight import RelightBasis, relight
from ibl_dr.mitsuba import wrappers as R
from ibl_dr.offline.transport import nearest_texel, real_scene, texel_of_points
from ibl_dr.scene.spec import ProbeRegion, Scene

log = logging.getLogger(__name__)


# --------------------------------------------------------------------------- layout (offline)


def fibonacci_directions(M: int) -> np.ndarray:
    """``M`` unit directions ``(M, 3)`` of the spherical Fibonacci lattice (equal areas)."""
    if M < 9:
        raise ValueError(f"M: the SH order-2 projection needs at least 9 directions, got {M}")
    k = np.arange(M) + 0.5
    y = 1.0 - 2.0 * k / M
    r = np.sqrt(np.maximum(0.0, 1.0 - y * y))
    phi = np.pi * (3.0 - np.sqrt(5.0)) * k
    return np.stack([r * np.cos(phi), y, r * np.sin(phi)], axis=1)


def grid_points(region: ProbeRegion) -> tuple[np.ndarray, tuple[int, int, int]]:
    """Probe positions ``(P, 3)`` (m) and the grid shape ``(nx, ny, nz)``; index
    ``(i·ny + j)·nz + k`` for grid cell ``(i, j, k)``."""
    shape = region.grid_shape()
    axes = [
        np.asarray(region.min_m)[a] + np.asarray(region.spacing_m)[a] * np.arange(shape[a])
        for a in range(3)
    ]
    X, Y, Z = np.meshgrid(*axes, indexing="ij")
    return np.stack([X, Y, Z], axis=-1).reshape(-1, 3), shape


@dataclass(frozen=True)
class ProbeLayout:
    """Offline part of the volume: the grid, the flags and the gather tables.

    ``positions`` ``(P, 3)`` m; ``shape`` grid ``(nx, ny, nz)``; ``origin``, ``spacing`` ``(3,)``
    m; ``valid`` ``(P,)`` (False: inside geometry); ``inside_fraction`` ``(P,)`` share of a
    probe's rays that hit the back of a surface; ``directions`` ``(M, 3)``; ``Yw`` ``(M, 9)``
    SH basis times the quadrature weight ``4π/M``; ``index`` ``(P, M)`` into the source vector
    ``[H·W relit texels | H·W sky texels | n_surfaces means]``; ``env_shape`` ``(H, W)``;
    ``surface_texels`` a list, per surface, of its texel indices."""

    positions: np.ndarray
    shape: tuple[int, int, int]
    origin: np.ndarray
    spacing: np.ndarray
    valid: np.ndarray
    inside_fraction: np.ndarray
    directions: np.ndarray
    Yw: np.ndarray
    index: np.ndarray
    env_shape: tuple[int, int]
    surface_texels: tuple[np.ndarray, ...]

    @property
    def n_probes(self) -> int:
        return len(self.positions)

    @functools.cached_property
    def valid_tree(self):
        """``(indices of the valid probes, a k-d tree of their positions)`` for the
        nearest-valid-probe fallback."""
        from scipy.spatial import cKDTree

        vp = np.flatnonzero(self.valid)
        if len(vp) == 0:
            raise ValueError("every probe of the volume lies inside geometry")
        return vp, cKDTree(self.positions[vp])


def surface_remap(scene: Scene, mscene) -> np.ndarray:
    """``(n_shapes + 1,)``: the scene surface index of each Mitsuba shape of the real-scene
    model ``mscene`` (in ``RayHits.shape_index`` order), then −1 (what the sky's −1 reads)."""
    names = [s.name for s in scene.surfaces]
    return np.array([names.index(i) for i in R.shape_ids(mscene)] + [-1])


def source_index(scene: Scene, hits, d: np.ndarray, surface_id: np.ndarray, far, remap):
    """Index ``(N,)`` into the source vector (:func:`source_vector`) of what each ray ``d``
    ``(N, 3)`` sees, from its first hits ``hits`` against the real-scene model: the sky texel
    of its direction where it escaped; the texel through which the capture point sees the hit,
    where that texel shows the hit's own surface (not sky past a grazing edge, not a neighbour
    across a silhouette); otherwise (hidden) the hit surface's mean. ``surface_id`` ``(H, W)``
    and ``far`` ``(H, W)`` as in :func:`probe_layout`; ``remap``: :func:`surface_remap`."""

    H, W = surface_id.shape
    n_tex = H * W
    sky_idx = n_tex + nearest_texel(d, H, W)
    tex = texel_of_points(scene, np.where(hits.valid[:, None], hits.position, 0.0), far)
    srf = np.where(hits.valid, remap[hits.shape_index], -1)
    seen = (tex >= 0) & (surface_id.ravel()[np.maximum(tex, 0)] == srf)
    return np.where(~hits.valid, sky_idx, np.where(seen, tex, 2 * n_tex + srf))


def probe_layout(
    scene: Scene,
    surface_id: np.ndarray,
    far: np.ndarray,
    *,
    region: ProbeRegion | None = None,
    M: int = 512,
    inside_threshold: float = 0.5,
    mscene=None,
    chunk: int = 1 << 20,
) -> ProbeLayout:
    """Trace ``M`` directions from every probe of ``region`` (default the scene's) against the
    real-scene model and build the gather tables.

    ``surface_id`` ``(H, W)`` the env map's surface per texel (−1 sky); ``far`` ``(H, W)`` the
    farthest hit distance over each texel's footprint
    (:func:`ibl_dr.offline.transport.footprint_distance_range`), deciding whether the capture point
    sees a hit point. A probe is inside geometry when more than ``inside_threshold`` of its rays hit
    the back of a surface."""

    region = region or scene.probes
    mscene = mscene or real_scene(scene)
    pos, shape = grid_points(region)
    dirs = fibonacci_directions(M)
    P = len(pos)
    remap = surface_remap(scene, mscene)
    index = np.empty((P, M), dtype=np.int64)
    sid_flat = surface_id.ravel()
    back = np.zeros(P)
    per = max(1, chunk // M)
    for a in range(0, P, per):
        b = min(P, a + per)
        o = np.repeat(pos[a:b], M, axis=0)
        d = np.tile(dirs, (b - a, 1))
        hits = R.cast_rays(mscene, o, d)
        index[a:b] = source_index(scene, hits, d, surface_id, far, remap).reshape(b - a, M)
        back[a:b] = hits.back.reshape(b - a, M).mean(axis=1)
    valid = back <= inside_threshold
    surface_texels = tuple(np.flatnonzero(sid_flat == k) for k in range(len(scene.surfaces)))
    Yw = sh9_basis(dirs) * (4.0 * np.pi / M)
    if (~valid).any():
        log.info("%d of %d probes lie inside geometry and are excluded", (~valid).sum(), P)
    return ProbeLayout(
        positions=pos,
        shape=shape,
        origin=np.asarray(region.min_m, dtype=np.float64),
        spacing=np.asarray(region.spacing_m, dtype=np.float64),
        valid=valid,
        inside_fraction=back,
        directions=dirs,
        Yw=Yw,
        index=index,
        env_shape=surface_id.shape,
        surface_texels=surface_texels,
    )


# --------------------------------------------------------------------------- gather


def source_vector(layout: ProbeLayout, surface_map: np.ndarray, sky_map: np.ndarray) -> np.ndarray:
    """The per-frame source ``(2·H·W + n_surfaces, 3)``: surface texels, sky texels, and each
    surface's mean over its texels (0 for a surface no texel shows)."""
    H, W = layout.env_shape
    flat = surface_map.reshape(H * W, 3)
    means = np.array(
        [flat[t].mean(axis=0) if len(t) else np.zeros(3) for t in layout.surface_texels]
    ).reshape(-1, 3)
    return np.concatenate([flat, sky_map.reshape(H * W, 3), means], axis=0)


def gather(layout: ProbeLayout, source: np.ndarray, probes: np.ndarray | None = None) -> np.ndarray:
    """SH coefficients ``(P', 9, C)`` of the probes ``probes`` (all by default) from a source
    vector ``(n_source, C)``: ``L_lm = Σ_j Yw_j,lm · source[index_j]`` — the paper's per-probe
    gather (one batched matrix product over the probes)."""
    idx = layout.index if probes is None else layout.index[probes]
    return np.matmul(layout.Yw.T, source[idx])


def lighting_source(layout: ProbeLayout, basis: RelightBasis) -> np.ndarray:
    """The source vector ``(n_source, 6)`` of ``basis``: its ``a`` map (with the sky texels) in
    the first three columns, its ``d`` map in the last three (:func:`source_vector`)."""
    zero = np.zeros_like(basis.sky)
    return np.concatenate(
        [source_vector(layout, basis.a, basis.sky), source_vector(layout, basis.d, zero)], axis=1
    )


# --------------------------------------------------------------------------- the volume


class IrradianceVolume:
    """Probe SH coefficients kept up to date frame by frame.

    ``update(Pa, Pd)`` — the linear-basis path: ``L = A·Pa + B·Pd`` (``O(P)``);
    ``regather(Pa, Pd)`` — the paper's path: relight the env map and re-gather every probe
    (``O(P·M)``); ``probes`` restricts either to a subset (the neighbourhood of the virtual
    objects, :func:`probes_near`). ``set_basis`` installs the relight basis of a new sun
    direction; a probe's ``A``, ``B`` are gathered from it when an update first reads the probe
    (a new sun costs the probes in use, not the whole volume)."""

    def __init__(self, layout: ProbeLayout, basis: RelightBasis, *, source=None):
        self.layout = layout
        self.coeffs = np.zeros((layout.n_probes, 9, 3))
        self.set_basis(basis, source=source)

    def set_basis(self, basis: RelightBasis, *, source: np.ndarray | None = None) -> None:
        """Install ``basis``; ``source``: its :func:`lighting_source` when the caller has it."""
        if basis.shape != self.layout.env_shape:
            raise ValueError(
                f"relight basis is {basis.shape}, the probe layout was built for "
                f"{self.layout.env_shape}"
            )
        self.basis = basis
        self._source = source
        # [A_r A_g A_b B_r B_g B_b] per (probe, lm): one small matrix product per frame
        self._AB = np.zeros((self.layout.n_probes, 9, 6))
        self._gathered = np.zeros(self.layout.n_probes, dtype=bool)

    @property
    def source(self) -> np.ndarray:
        """The basis's source vector ``(n_source, 6)`` (:func:`lighting_source`), made once."""
        if self._source is None:
            self._source = lighting_source(self.layout, self.basis)
        return self._source

    def _basis_of(self, probes: np.ndarray | None) -> np.ndarray:
        """``_AB`` with the probes ``probes`` (all by default) gathered for the current basis."""
        if probes is None:
            todo = np.flatnonzero(~self._gathered)
        else:
            p = np.asarray(probes)
            todo = p[~self._gathered[p]]
        if len(todo):
            self._AB[todo] = gather(self.layout, self.source, todo)
            self._gathered[todo] = True
        return self._AB

    @property
    def A(self) -> np.ndarray:
        """``(P, 9, 3)`` SH coefficients per unit ``Pa`` (every probe gathered)."""
        return self._basis_of(None)[..., :3]

    @property
    def B(self) -> np.ndarray:
        """``(P, 9, 3)`` SH coefficients per unit ``Pd`` (every probe gathered)."""
        return self._basis_of(None)[..., 3:]

    @staticmethod
    def _lighting_matrix(Pa, Pd) -> np.ndarray:
        Pa = np.asarray(Pa, dtype=np.float64).reshape(3)
        Pd = np.asarray(Pd, dtype=np.float64).reshape(3)
        return np.concatenate([np.diag(Pa), np.diag(Pd)], axis=0)  # (6, 3)

    def update(self, Pa, Pd, probes: np.ndarray | None = None) -> np.ndarray:
        """Linear-basis update of ``coeffs`` (in place; ``L = A·Pa + B·Pd``) and return it."""
        D = self._lighting_matrix(Pa, Pd)
        P = self.layout.n_probes
        AB = self._basis_of(probes)
        if probes is None:
            np.matmul(AB.reshape(P * 9, 6), D, out=self.coeffs.reshape(P * 9, 3))
        else:
            self.coeffs[probes] = AB[probes] @ D
        return self.coeffs

    def regather(self, Pa, Pd, probes: np.ndarray | None = None) -> np.ndarray:
        """The paper's update: relight the env map, then gather the probes from it."""
        P = relight(self.basis, Pa, Pd)
        sky = self.basis.sky * np.asarray(Pa, dtype=np.float64).reshape(3)
        L = gather(self.layout, source_vector(self.layout, P, sky), probes)
        if probes is None:
            self.coeffs[:] = L
        else:
            self.coeffs[probes] = L
        return self.coeffs

    def irradiance(self, points: np.ndarray, normals: np.ndarray) -> np.ndarray:
        """Irradiance ``(N, 3)`` at ``points`` ``(N, 3)`` for unit ``normals`` ``(N, 3)``."""
        return sh9_irradiance(interpolate(self.layout, self.coeffs, points), normals)


# --------------------------------------------------------------------------- lookup


def _cell(layout: ProbeLayout, points: np.ndarray):
    n = np.asarray(layout.shape)
    u = (np.asarray(points, dtype=np.float64) - layout.origin) / layout.spacing
    outside = np.any((u < -1e-9) | (u > n - 1 + 1e-9), axis=1)
    u = np.clip(u, 0, n - 1)
    i0 = np.minimum(np.floor(u).astype(int), np.maximum(n - 2, 0))
    f = u - i0
    return i0, f, outside


def _flat(layout: ProbeLayout, i: np.ndarray) -> np.ndarray:
    _, ny, nz = layout.shape
    return (i[..., 0] * ny + i[..., 1]) * nz + i[..., 2]


def trilinear_weights(layout: ProbeLayout, points: np.ndarray):
    """``(indices (N, 8), weights (N, 8), outside (N,))``: the 8 probes around each point and
    their trilinear weights, flagged probes at weight 0 and the rest renormalised; where all 8
    are flagged, the nearest valid probe takes weight 1. ``outside``: points clamped to the
    region."""
    n = np.asarray(layout.shape)
    i0, f, outside = _cell(layout, points)
    corners = np.array([[a, b, c] for a in (0, 1) for b in (0, 1) for c in (0, 1)])
    idx = np.minimum(i0[:, None, :] + corners[None], n - 1)
    w = np.prod(np.where(corners[None] == 1, f[:, None, :], 1.0 - f[:, None, :]), axis=2)
    flat = _flat(layout, idx)
    w = np.where(layout.valid[flat], w, 0.0)
    tot = w.sum(axis=1)
    empty = tot <= 1e-12
    if empty.any():
        vp, tree = layout.valid_tree
        near = vp[tree.query(np.asarray(points, dtype=np.float64)[empty])[1]]
        flat[empty] = near[:, None]
        w[empty] = 0.0
        w[empty, 0] = 1.0
        tot = w.sum(axis=1)
    # flagged corners point at the heaviest corner (weight 0): a flagged probe is never read
    best = flat[np.arange(len(flat)), np.argmax(w, axis=1)]
    flat = np.where(w > 0, flat, best[:, None])
    return flat, w / tot[:, None], outside


def interpolate(layout: ProbeLayout, coeffs: np.ndarray, points: np.ndarray) -> np.ndarray:
    """SH coefficients ``(N, 9, 3)`` at ``points`` ``(N, 3)`` by trilinear interpolation."""
    flat, w, outside = trilinear_weights(layout, points)
    if outside.any():
        log.debug("%d of %d points lie outside the probe region (clamped)", outside.sum(), len(w))
    return np.einsum("nj,njkc->nkc", w, coeffs[flat])


def probes_near(layout: ProbeLayout, points: np.ndarray, *, margin: int = 0) -> np.ndarray:
    """Indices of the probes a lookup at ``points`` ``(N, 3)`` reads (the valid corners of their
    cells, or the nearest valid probe); with ``margin > 0`` also every probe of the points'
    bounding box of cells grown by ``margin`` cells (objects that move a little between updates).
    The neighbourhood-only update the paper suggests."""
    flat, _, _ = trilinear_weights(layout, points)
    if margin == 0:
        return np.unique(flat)
    n = np.asarray(layout.shape)
    i0, _, _ = _cell(layout, points)
    lo = np.maximum(i0.min(axis=0) - margin, 0)
    hi = np.minimum(i0.max(axis=0) + 1 + margin, n - 1)
    ax = [np.arange(lo[a], hi[a] + 1) for a in range(3)]
    box = _flat(layout, np.stack(np.meshgrid(*ax, indexing="ij"), axis=-1).reshape(-1, 3))
    return np.unique(np.concatenate([box[layout.valid[box]], flat.ravel()]))
