"""Env-map relighting: the capture re-lit for a frame's estimated ``Pa``, ``Pd`` and sun ``l``.

Reference: T. Jensen, M. S. Andersen and C. B. Madsen, GRAPP 2006 — every surface texel of the
albedo env map is re-shaded with the frame's lighting,

    paper:  P = ρ/π · (c·Pa + s·Pd·max(n·l, 0))
    ours:   P = ρ/π · (c·Pa + Pd·(s·max(n·l, 0) + b(l)))      (the sun bounce, DESIGN.md)

and the sky texels are set from ``Pa``: ``L̂·Pa`` with ``L̂`` the normalised sky shape (horizontal
irradiance 1): the uniform dome ``1/π`` above the horizon (the paper's) or the offline sky's
shape. Everything is linear in ``(Pa, Pd)``, so a relit map is ``a·Pa + d·Pd`` with two per-texel
bases (:class:`RelightBasis`) that depend only on the sun direction; they are rebuilt when the
sun moved more than a threshold (:class:`ibl_dr.offline.transport.SunMapCache`).

Shapes: maps ``(H, W, 3)`` float, radiance in the capture's unit per unit ``Pa`` (``a``) or per
unit ``Pd`` (``d``); ``Pa``, ``Pd`` ``(3,)`` RGB irradiance.
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ibl_dr.core.exr import read_exr
from ibl_dr.core.kernels import relight as relight_kernel
from ibl_dr.offline import transport as O
from ibl_dr.offline.cie import cie_sky_map
from ibl_dr.offline.filters import EdgeAwareFilter
from ibl_dr.offline.folder import read_offline
from ibl_dr.offline.sky import SkyShapeSource, load_sky_source
from ibl_dr.offline.transport import normalised_sky, uniform_sky

MODELS = ("2term", "3term")
_TILE = 128  # texels per vectorised inner loop of the relight kernel


@dataclass(frozen=True)
class RelightBasis:
    """Per-texel bases of a relit env map for one sun direction ``l``.

    ``a`` ``(H, W, 3)``: radiance per unit ``Pa`` — ``ρ/π·c`` on surfaces, the sky shape ``L̂`` on
    sky texels. ``d`` ``(H, W, 3)``: radiance per unit ``Pd`` — ``ρ/π·(s·max(n·l, 0) [+ b])`` on
    surfaces, 0 on sky. ``sky`` ``(H, W, 3)``: ``L̂`` in every direction (completed behind the
    scene; what a probe sees where the capture point saw a building). ``surface`` ``(H, W)``:
    texels showing a surface. ``model``: ``"2term"`` (paper) or ``"3term"`` (with ``b``)."""

    a: np.ndarray
    d: np.ndarray
    sky: np.ndarray
    surface: np.ndarray
    l: np.ndarray
    model: str

    @property
    def shape(self) -> tuple[int, int]:
        return self.surface.shape

    @functools.cached_property
    def planes(self) -> tuple[np.ndarray, np.ndarray]:
        """``a`` and ``d`` as flat float32 channels ``(3·H·W,)``, what :func:`relight` reads.

        Float32 halves the bytes a relit map reads (the relight is bandwidth-bound: it reads two
        bases to write one map) at a relative rounding of ≤ 2⁻²⁴ per term — below the precision
        of the half/float EXR captures the bases are made from."""
        return (
            np.ascontiguousarray(self.a, dtype=np.float32).reshape(-1),
            np.ascontiguousarray(self.d, dtype=np.float32).reshape(-1),
        )


def relight_basis(
    rho: np.ndarray,
    c: np.ndarray,
    s: np.ndarray,
    normal: np.ndarray,
    l: np.ndarray,
    sky_shape: np.ndarray,
    surface: np.ndarray,
    *,
    b: np.ndarray | None = None,
    model: str = "3term",
) -> RelightBasis:
    """Build the :class:`RelightBasis` from the offline env maps.

    ``rho`` ``(H, W, 3)`` albedo; ``c`` ``(H, W, 3)`` or ``(H, W)`` sky weight for the sky shape
    used; ``s`` ``(H, W)`` sun visibility in [0, 1] (binary, the paper's, or fractional over the
    texel's footprint); ``normal`` ``(H, W, 3)`` unit; ``l`` ``(3,)`` toward the sun;
    ``sky_shape`` ``(H, W, 3)`` normalised sky ``L̂``; ``surface`` ``(H, W)`` bool; ``b``
    ``(H, W, 3)`` sun-bounce basis (required for ``"3term"``)."""
    if model not in MODELS:
        raise ValueError(f"model must be one of {MODELS}, got {model!r}")
    H, W = surface.shape
    for name, x in (("rho", rho), ("normal", normal), ("sky_shape", sky_shape)):
        if np.shape(x) != (H, W, 3):
            raise ValueError(f"{name}: expected shape {(H, W, 3)}, got {np.shape(x)}")
    c = np.asarray(c, dtype=np.float64)
    c = c[..., None] if c.shape == (H, W) else c
    if c.shape != (H, W, 3) or np.shape(s) != (H, W):
        raise ValueError(f"c / s: expected {(H, W, 3)} / {(H, W)}, got {c.shape} / {np.shape(s)}")
    if model == "3term":
        if b is None or np.shape(b) != (H, W, 3):
            raise ValueError(f"b: the 3-term model needs shape {(H, W, 3)}, got {np.shape(b)}")
    l = np.asarray(l, dtype=np.float64)
    l = l / np.linalg.norm(l)
    srf = surface[..., None]
    rho_pi = np.asarray(rho, dtype=np.float64) / np.pi
    g = np.asarray(s, dtype=np.float64) * np.maximum(np.asarray(normal) @ l, 0.0)
    direct = g[..., None] + (np.asarray(b, dtype=np.float64) if model == "3term" else 0.0)
    sky = np.asarray(sky_shape, dtype=np.float64)
    a = np.where(srf, rho_pi * c, sky)
    d = np.where(srf, rho_pi * direct, 0.0)
    return RelightBasis(a=a, d=d, sky=sky, surface=surface, l=l, model=model)


def relight(basis: RelightBasis, Pa, Pd, *, out: np.ndarray | None = None) -> np.ndarray:
    """The relit env map ``P = a·Pa + d·Pd`` ``(H, W, 3)`` float64 (the paper's equation when
    the basis is 2-term), from the float32 :attr:`RelightBasis.planes`: relative error ≤ 2⁻²³
    against the float64 product. ``out``: an ``(H, W, 3)`` array to write into (no allocation
    per frame)."""
    Pa = np.asarray(Pa, dtype=np.float64).reshape(3)
    Pd = np.asarray(Pd, dtype=np.float64).reshape(3)
    H, W = basis.shape
    if out is None:
        out = np.empty((H, W, 3))
    elif out.shape != (H, W, 3) or out.dtype != np.float64 or not out.flags.c_contiguous:
        raise ValueError(f"out: expected a C-contiguous float64 {(H, W, 3)} array")

    a, d = basis.planes
    relight_kernel(a, d, np.tile(Pa, _TILE), np.tile(Pd, _TILE), out.reshape(-1))
    return out


# --------------------------------------------------------------------------- offline inputs


@dataclass(frozen=True)
class EnvMaps:
    """The offline env maps relighting needs (read by :func:`load_envmaps`), ``(H, W, …)``:
    albedo ``rho``, ``normal``, ``position`` (m), ``surface_id`` (−1 sky), ``surface`` mask,
    the completed sky ``L_sky`` and its shape ``sky_shape`` (horizontal irradiance 1), and —
    for the capture's own sun ``l_capture`` — the sky weights ``c_uniform`` / ``c_shape``, the
    footprint sun visibility ``s`` and the bounce basis ``b``."""

    rho: np.ndarray
    normal: np.ndarray
    position: np.ndarray
    surface_id: np.ndarray
    surface: np.ndarray
    L_sky: np.ndarray
    sky_shape: np.ndarray
    c_uniform: np.ndarray
    c_shape: np.ndarray
    s: np.ndarray
    b: np.ndarray
    distance: np.ndarray
    l_capture: np.ndarray
    surface_albedo: dict
    sky: SkyShapeSource

    def downsampled(self, f: int) -> EnvMaps:
        """The maps at ``1/f`` of the resolution (``f`` divides ``H`` and ``W``): radiometric
        maps (``rho``, ``L_sky``, ``c_*``, ``s``, ``b``) box-averaged over ``f × f`` texels, as a
        coarser capture would record them; geometric ones (``normal``, ``position``,
        ``distance``, ``surface_id``) taken at the texel nearest each block's centre, so every
        coarse texel keeps one surface's geometry."""

        f = int(f)
        H, W = self.surface_id.shape
        if f < 1 or H % f or W % f:
            raise ValueError(f"EnvMaps.downsampled: factor {f} must divide the map size {H}×{W}")
        if f == 1:
            return self

        def box(x):
            return x.reshape(H // f, f, W // f, f, *x.shape[2:]).mean(axis=(1, 3))

        def pick(x):
            return x[f // 2 :: f, f // 2 :: f]

        sid = pick(self.surface_id)
        L_sky = box(self.L_sky)
        return dataclasses.replace(
            self,
            rho=box(self.rho),
            normal=pick(self.normal),
            position=pick(self.position),
            surface_id=sid,
            surface=sid >= 0,
            L_sky=L_sky,
            sky_shape=normalised_sky(L_sky)[0],
            c_uniform=box(self.c_uniform),
            c_shape=box(self.c_shape),
            s=box(self.s),
            b=box(self.b),
            distance=pick(self.distance),
        )


def load_envmaps(offline_dir: str | Path, *, sky_carry: str = "ratio") -> EnvMaps:
    """Read the env maps written by ``ibl-dr offline`` into ``offline_dir``; a missing file is a
    ``FileNotFoundError`` naming it and the command that makes it. ``sky_carry``: how the
    measured sky is carried to other suns (:data:`ibl_dr.offline.sky.CARRY_METHODS`)."""
    d = Path(offline_dir)

    def m(name: str) -> np.ndarray:
        f = d / f"{name}.exr"
        if not f.is_file():
            raise FileNotFoundError(
                f"{f}: missing offline map; run `ibl-dr offline SCENE --out {d}`"
            )
        return read_exr(f, negative="keep").astype(np.float64)

    def m1(name: str) -> np.ndarray:  # one-channel maps
        x = m(name)
        return x if x.ndim == 2 else x[..., 0]

    rep = read_offline(d).require("sun", "albedo")
    sid = np.round(m1("envmap_surface_id")).astype(int)
    L_sky = m("sky_completed")
    shape, _ = normalised_sky(L_sky)
    return EnvMaps(
        rho=m("albedo_inverse_gi"),
        normal=m("envmap_normal"),
        position=m("envmap_position"),
        surface_id=sid,
        surface=sid >= 0,
        L_sky=L_sky,
        sky_shape=shape,
        c_uniform=m("sky_weight_fast"),
        c_shape=m("sky_weight_shape_fast"),
        s=m1("envmap_shadow_footprint"),
        b=m("sun_bounce"),
        distance=m1("envmap_distance"),
        l_capture=np.asarray(rep.sun.l, dtype=np.float64),
        surface_albedo=rep.albedo.surface_mean,
        sky=load_sky_source(d, rep, method=sky_carry),
    )


def capture_basis(maps: EnvMaps, *, sky: str = "shape", model: str = "3term") -> RelightBasis:
    """The :class:`RelightBasis` for the capture's own sun, from the offline maps alone."""

    if sky not in ("shape", "uniform"):
        raise ValueError(f"sky must be 'shape' or 'uniform', got {sky!r}")
    H, W = maps.surface.shape
    shape = maps.sky_shape if sky == "shape" else uniform_sky(H, W)
    c = maps.c_shape if sky == "shape" else maps.c_uniform
    return relight_basis(
        maps.rho, c, maps.s, maps.normal, maps.l_capture, shape, maps.surface, b=maps.b, model=model
    )


class SunRelighter:
    """Relight bases for any sun direction, regenerated only when the sun moved more than
    ``threshold_deg`` (:class:`ibl_dr.offline.transport.SunMapCache`).

    Per new sun ``l``: the footprint sun visibility ``s(l)`` (shadow rays from ``sub²`` points per
    texel; binary per ray as in the paper, averaged over the footprint), the bounce basis ``b(l)``
    (Mitsuba path tracing, ``b_spp`` per texel, edge-aware smoothing) and, for ``sky="shape"``,
    the sky shape of the fitted sky model for ``l`` with its sky weight ``c`` (the fast radiosity,
    :func:`ibl_dr.offline.transport.sky_weight_fast`). The capture's own sun reuses the offline
    maps. ``s`` is traced for every sun past ``threshold_deg``; the smooth, path-traced ``b``, sky
    shape and ``c`` only past ``smooth_threshold_deg`` (:attr:`smooth_cache`), as in
    :class:`ibl_dr.perframe.estimator.FrameEstimator`."""

    def __init__(
        self,
        scene,
        maps: EnvMaps,
        *,
        sky: str = "shape",
        model: str = "3term",
        threshold_deg: float = 0.5,
        smooth_threshold_deg: float = 2.0,
        b_spp: int = 32,
        c_rays: int = 32,
        sub: int = 2,
    ):

        if sky not in ("shape", "uniform"):
            raise ValueError(f"sky must be 'shape' or 'uniform', got {sky!r}")
        self.scene, self.maps, self.sky, self.model = scene, maps, sky, model
        self.b_spp, self.c_rays, self.sub = b_spp, c_rays, sub
        H, W = maps.surface.shape
        self.mscene = O.real_scene(scene)
        self.g = O.envmap_gbuffer(scene, height=H, width=W, mscene=self.mscene)
        _, self.far = O.footprint_distance_range(scene, height=H, width=W, mscene=self.mscene)
        if not smooth_threshold_deg >= threshold_deg:
            raise ValueError(
                f"SunRelighter: smooth_threshold_deg ({smooth_threshold_deg}) must be ≥ "
                f"threshold_deg ({threshold_deg})"
            )
        self.cache = O.SunMapCache(self._compute, threshold_deg=threshold_deg)
        self.smooth_cache = O.SunMapCache(self._smooth, threshold_deg=smooth_threshold_deg)
        self._footprint = None  # the capture point's footprint hits, made on the first sun
        self._overcast_sky = None  # (L̂, a) of the CIE overcast sky, made on first use
        self._sky_rays = None  # (EscapedRays, GatherHits) of the sky weight, cast on first use
        self._overcast_basis = None  # (the basis it was made from, the overcast basis)

    def basis(self, l) -> RelightBasis:
        """The relight basis for sun direction ``l`` (cached while the sun moves ≤ threshold)."""
        return self.cache.get(l)

    def overcast(self, basis: RelightBasis) -> RelightBasis:
        """``basis`` with the sky of the CIE standard overcast sky (type 1) instead of the
        captured one — its shape on the sky texels and its sky weight ``c`` on the surfaces
        (the fast radiosity, made once on first use: the sky is the same for every sun) — for
        the frames whose estimate found that sky fitting better
        (:meth:`ibl_dr.perframe.estimator.FrameEstimator._sky_choice`); the sun terms are kept."""

        if self._overcast_sky is None:
            m = self.maps
            shape = cie_sky_map(1, (0.0, 1.0, 0.0), (1.0, 1.0, 1.0), height=m.surface.shape[0])
            c = self._sky_weight(shape)
            self._overcast_sky = (shape, np.where(m.surface[..., None], m.rho / np.pi * c, shape))
        if self._overcast_basis is None or self._overcast_basis[0] is not basis:
            shape, a = self._overcast_sky
            self._overcast_basis = (basis, dataclasses.replace(basis, a=a, sky=shape))
        return self._overcast_basis[1]

    def _compute(self, l: np.ndarray) -> RelightBasis:

        m = self.maps
        if np.degrees(np.arccos(np.clip(l @ m.l_capture, -1, 1))) <= self.cache.threshold_deg:
            return capture_basis(m, sky=self.sky, model=self.model)
        H, W = m.surface.shape
        if self._footprint is None:  # the model's, for every sun: only shadow rays per sun
            self._footprint = O.footprint_hits(
                self.scene, height=H, width=W, sub=self.sub, mscene=self.mscene
            )
        s = O.footprint_sun_visibility(
            self.scene, l, height=H, width=W, sub=self.sub, mscene=self.mscene,
            hits=self._footprint,
        )  # fmt: skip
        self._s = s  # the guide of b's filter when the smooth terms are traced for this l
        b, shape, c = self.smooth_cache.get(l)  # the nearest earlier sun's, within its threshold
        return relight_basis(m.rho, c, s, m.normal, l, shape, m.surface, b=b, model=self.model)

    def _sky_weight(self, shape: np.ndarray) -> np.ndarray:
        """The fast sky weight ``c`` ``(H, W, 3)`` of the normalised sky ``shape`` on the env
        map's surfaces: the rays cast on the first call, each sky a gather over them
        (:func:`ibl_dr.offline.transport.escaped_rays`, :func:`~ibl_dr.offline.transport.
        gather_hits`; the same rays and result as casting them per sky)."""
        if self._sky_rays is None:
            self._sky_rays = (
                O.escaped_rays(self.mscene, self.g, rays=4 * self.c_rays),
                O.gather_hits(self.mscene, self.scene, self.g, self.far, rays=self.c_rays),
            )
        escaped, gather = self._sky_rays
        return O.sky_weight_fast(
            self.mscene, self.scene, self.g, self.far, self.maps.surface_albedo,
            sky_shape=shape, rays=self.c_rays, visibility=escaped.visibility(shape),
            gather=gather,
        )  # fmt: skip

    def _smooth(self, l: np.ndarray):
        """``(b, sky shape, c)`` for sun ``l``: the path-traced, slowly varying terms."""

        m = self.maps
        H, W = m.surface.shape
        s = self._s
        b = None
        if self.model == "3term":
            b, _ = O.sun_bounce_basis(self.scene, self.g, m.surface_albedo, l, spp=self.b_spp)
            b = EdgeAwareFilter.for_gbuffer(self.g, s=s)(b)
        if self.sky == "shape":
            shape = m.sky.shape(l, height=H)
            c = self._sky_weight(shape)
        else:
            shape, c = O.uniform_sky(H, W), m.c_uniform
        return b, shape, c
