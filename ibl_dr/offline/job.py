"""The offline job's steps (``ibl-dr offline``; Jensen, Andersen & Madsen 2006, sec. 4): each a
function of the scene and earlier steps' results that returns a small frozen dataclass, whose
``to_json`` is its section of ``offline.json`` (:mod:`ibl_dr.offline.folder`).

Order: G-buffers → sun in the capture → sky fit and completion → sun visibility ``s(l)`` → sun
irradiance ``Pd`` → albedo ``ρ`` (naive, inverse GI) → sky weight ``c`` → sun bounce ``b(l)`` →
normals → camera maps → the written maps. Env-map arrays are ``(H, W, k)`` in the capture's
texel layout, camera arrays ``(h, w, k)`` in its pixels; radiance is in the capture's unit, ``Pa``
and ``Pd`` RGB irradiance in it. The orchestration (progress, timings, cache) and the scores
against a scene's true albedo (which need :mod:`ibl_dr.evaluate`) are :mod:`ibl_dr.cli.offline`'s.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ibl_dr.core.display import contact_sheet, normals_to_display, to_display
from ibl_dr.core.exr import write_exr
from ibl_dr.core.io import write_png
from ibl_dr.offline import transport as O
from ibl_dr.offline.albedo import InverseGIResult, NaiveAlbedo, inverse_gi, naive_albedo
from ibl_dr.offline.capture_sun import SunDetection, detect_sun
from ibl_dr.offline.filters import EdgeAwareFilter
from ibl_dr.offline.normals import NormalMap, two_pass_normal_envmap
from ibl_dr.offline.sky import (
    TURBIDITIES,
    SkyFit,
    complete_sky,
    fit_sky,
    horizontal_sky_irradiance,
    seen_sky_fraction,
)
from ibl_dr.offline.sun_removal import remove_sun
from ibl_dr.offline.transport import GBuffer
from ibl_dr.offline.uv_albedo import SurfaceTexture, surface_texture, write_textures
from ibl_dr.scene.spec import Scene
from ibl_dr.scene.sun import SunPosition, sun_position

# --------------------------------------------------------------------------- G-buffers


@dataclass(frozen=True)
class GBuffers:
    """``env`` the env map's and ``camera`` the camera's G-buffer; ``far`` ``(H, W)`` the
    footprint's farthest hit (m); ``env_diffuse``/``camera_diffuse`` their diffuse-surface masks.
    The camera's are ``None`` for a scene without ``[camera]`` (the albedo step alone)."""

    env: GBuffer
    camera: GBuffer | None
    far: np.ndarray
    env_diffuse: np.ndarray
    camera_diffuse: np.ndarray | None


def gbuffers(scene: Scene, mscene, H: int, W: int) -> GBuffers:
    """Env-map and camera G-buffers by Mitsuba ray casting, and the footprint depth range."""
    g = O.envmap_gbuffer(scene, height=H, width=W, mscene=mscene)
    gc = O.camera_gbuffer(scene, mscene=mscene) if scene.camera is not None else None
    _near, far = O.footprint_distance_range(scene, height=H, width=W, mscene=mscene)
    diffuse = np.array([s.diffuse for s in scene.surfaces] + [False])
    return GBuffers(
        env=g,
        camera=gc,
        far=far,
        env_diffuse=(~g.sky) & diffuse[g.surface_id],
        camera_diffuse=(~gc.sky) & diffuse[gc.surface_id] if gc is not None else None,
    )


# --------------------------------------------------------------------------- sun and sky


@dataclass(frozen=True)
class CaptureSun:
    """The solar model's sun at the capture time (``position``) and the sun found in the
    capture (``detection``); ``l`` (3,) the model's unit vector to the sun."""

    position: SunPosition
    detection: SunDetection

    @property
    def l(self) -> np.ndarray:  # noqa: E743 (the paper's sun vector l)
        return self.position.direction

    def to_json(self) -> dict:
        sp, det = self.position, self.detection
        rep = {
            "model_direction": self.l.tolist(),
            "model_elevation_deg": sp.elevation_deg,
            "model_azimuth_deg": sp.azimuth_deg,
            "detection": det.to_json(),
        }
        if det.sun_visible and det.direction is not None:
            rep["detection_vs_model_deg"] = float(
                np.degrees(np.arccos(np.clip(det.direction @ self.l, -1, 1)))
            )
        return rep


def capture_sun(scene: Scene, L: np.ndarray) -> CaptureSun:
    """Solar position at the capture time; the sun detected in the capture ``L``."""
    sp = sun_position(scene.site, scene.capture.time)
    return CaptureSun(sp, detect_sun(L.astype(np.float32), name=str(scene.capture.file)))


def check_daylight(scene: Scene, sun: CaptureSun) -> None:
    """:class:`ValueError` when the sun is below the horizon at the capture time."""
    sp = sun.position
    if not sp.above_horizon:
        raise ValueError(
            f"{scene.file}: the sun is below the horizon at the capture time "
            f"(elevation {sp.elevation_deg:.2f}°); offline maps need a daylight "
            "capture"
        )


@dataclass(frozen=True)
class Sky:
    """``L_nosun`` the capture with its sun removed, ``fit`` the Hosek–Wilkie fit, ``L_sky``
    the sky completed where the scene hides it, ``Pa`` (3,) its horizontal irradiance,
    ``shape`` = ``L_sky / Pa``, ``seen_fraction`` of ``Pa`` from the texels the capture saw."""

    L_nosun: np.ndarray
    fit: SkyFit
    L_sky: np.ndarray
    Pa: np.ndarray
    shape: np.ndarray
    seen_fraction: float

    def to_json(self) -> dict:
        fit = self.fit
        return {
            "Pa": self.Pa.tolist(),
            "fit_turbidity": fit.turbidity,
            "fit_scale": fit.scale.tolist(),
            "fit_log_rms": fit.log_rms,
            "fit_texels": fit.n_texels,
            "fit_at_grid_edge": fit.turbidity in (TURBIDITIES[0], TURBIDITIES[-1]),
            "completion": "model × per-elevation median ratio of the seen sky",
            "completion_log_rms": fit.completion_log_rms,
            # the per-frame sky: the measurement at the capture's sun, carried to others
            # (ibl_dr.offline.sky.SkyShapeSource); the fit completes the hidden sky
            "source": "measured",
            "seen_fraction": self.seen_fraction,
        }


def sky(scene: Scene, L: np.ndarray, gb: GBuffers, sun: CaptureSun) -> Sky:
    """The sky with the sun removed, completed where the scene hides it (fitted Hosek–Wilkie),
    its horizontal irradiance ``Pa`` and its normalised shape."""
    det, g = sun.detection, gb.env
    L_nosun = remove_sun(L, det) if det.sun_visible else L.copy()
    if not np.any(L_nosun[g.sky] > 0):
        raise ValueError(
            f"{scene.capture.file}: every sky texel of the capture is 0: no skylight to fit "
            "(a black or unexposed capture?)"
        )
    try:
        fit = fit_sky(L_nosun, g.sky, sun.l)
    except ValueError as e:
        raise ValueError(f"{scene.capture.file}: {e}") from e
    L_sky = complete_sky(L_nosun, g.sky, fit)
    Pa = horizontal_sky_irradiance(L_sky)
    return Sky(L_nosun, fit, L_sky, Pa, L_sky / Pa, seen_sky_fraction(g.sky, L_sky))


# --------------------------------------------------------------------------- shadows and Pd


@dataclass(frozen=True)
class Shadows:
    """Sun visibility ``s(l)``, ``(H, W)`` env map / ``(h, w)`` camera: binary (one shadow ray,
    the paper's) and ``*_fractional`` (rays over the solar disc); ``env_footprint`` over each
    texel's footprint; ``n_dot_l`` the env map's ``n·l`` (0 on sky)."""

    env: np.ndarray
    env_fractional: np.ndarray
    camera: np.ndarray | None
    camera_fractional: np.ndarray | None
    env_footprint: np.ndarray
    n_dot_l: np.ndarray


def shadows(scene: Scene, mscene, gb: GBuffers, l: np.ndarray, *, disc_rays: int) -> Shadows:
    """Shadow rays toward the sun ``l``, for the env map and the camera."""
    g, gc = gb.env, gb.camera
    H, W = g.shape
    return Shadows(
        env=O.shadow_map(mscene, g, l),
        env_fractional=O.shadow_map(mscene, g, l, disc_rays=disc_rays),
        camera=O.shadow_map(mscene, gc, l) if gc is not None else None,
        camera_fractional=O.shadow_map(mscene, gc, l, disc_rays=disc_rays) if gc else None,
        env_footprint=O.footprint_sun_visibility(scene, l, height=H, width=W, mscene=mscene),
        n_dot_l=np.where(g.sky, 0.0, g.normal @ l),
    )


def pd_from_shadows(L, *, s, n_dot_l, c, Pa, surface_id, mask, min_texels=200):
    """Sun irradiance Pd (RGB) from lit and shadowed texels of the same surface, for a capture
    whose sun is clipped: per surface, least squares of ``L = α·c·Pa + β·s·max(n·l, 0)`` over
    its texels (α = ρ̄/π, β = ρ̄·Pd/π), ``Pd = β/α``; the surface with the most lit *and*
    shadowed texels wins. Interreflection read as sky makes this an underestimate."""
    best = None
    for k in np.unique(surface_id[mask]):
        sel = mask & (surface_id == k)
        lit = sel & (s > 0.99) & (n_dot_l > 0.2)
        shd = sel & (s < 0.01)
        n_min = min(int(lit.sum()), int(shd.sum()))
        if n_min < min_texels or (best and n_min <= best[0]):
            continue
        use = lit | shd
        X = np.stack([np.ones(use.sum()), (s * np.maximum(n_dot_l, 0))[use]], axis=1)
        Pd = np.empty(3)
        for ch in range(3):
            A = X * np.stack([c[use, ch] * Pa[ch], np.ones(use.sum())], axis=1)
            coef, *_ = np.linalg.lstsq(A, L[use, ch], rcond=None)
            Pd[ch] = coef[1] / coef[0] if coef[0] > 0 else np.nan
        best = (n_min, int(k), Pd)
    if best is None or not np.all(np.isfinite(best[2])):
        return None, None
    return np.maximum(best[2], 0.0), best[1]


@dataclass(frozen=True)
class SunIrradiance:
    """``Pd`` (3,) the sun's normal irradiance and ``source`` where it came from."""

    Pd: np.ndarray
    source: str


def sun_irradiance(
    scene: Scene, mscene, L, gb: GBuffers, sun: CaptureSun, sky_: Sky, sh: Shadows, *, rays: int
) -> SunIrradiance:
    """``Pd`` from the capture's sun disc when it is measurable, else from lit and shadowed
    texels of one surface (:func:`pd_from_shadows`, ``c`` the capture sky's visibility)."""
    det, g = sun.detection, gb.env
    if det.sun_visible and not det.clipped and det.irradiance is not None:
        return SunIrradiance(np.asarray(det.irradiance, dtype=np.float64), "capture sun disc")
    V_shape = O.sky_visibility(mscene, g, sky_shape=sky_.shape, rays=rays)
    Pd, k = pd_from_shadows(
        L, s=sh.env, n_dot_l=sh.n_dot_l, c=V_shape, Pa=sky_.Pa, surface_id=g.surface_id,
        mask=gb.env_diffuse,
    )  # fmt: skip
    if Pd is None:
        return SunIrradiance(np.zeros(3), "unavailable")
    return SunIrradiance(Pd, f"lit/shadowed texels of {scene.surfaces[k].name}")


def sun_json(sun: CaptureSun, pd: SunIrradiance) -> dict:
    """``offline.json: sun``: the model, the detection and ``Pd``."""
    rep = sun.to_json()
    rep.update(Pd=pd.Pd.tolist(), Pd_source=pd.source, clipped=bool(sun.detection.clipped))
    return rep


# --------------------------------------------------------------------------- albedo


def albedo_naive(
    L, gb: GBuffers, sky_: Sky, sh: Shadows, pd: SunIrradiance, c: np.ndarray
) -> NaiveAlbedo:
    """The paper's division, ``c`` ``(H, W)`` the sky visibility."""
    return naive_albedo(
        L, c=c, s=sh.env, n_dot_l=sh.n_dot_l, Pa=sky_.Pa, Pd=pd.Pd, valid=gb.env_diffuse
    )


def inverse_gi_inputs(
    gb: GBuffers, sky_: Sky, sun: CaptureSun, pd: SunIrradiance, nv: NaiveAlbedo, P: dict, truth
) -> dict:
    """The arguments of :func:`ibl_dr.offline.albedo.inverse_gi` every method shares; ``truth``
    (or ``None``) only scores its iterations."""
    g = gb.env
    return dict(
        fit_mask=~g.sky,
        score_mask=gb.env_diffuse,
        rho_init=nv.rho,
        L_sky=np.maximum(sky_.L_sky, 0).astype(np.float32),
        sun=(sun.l, pd.Pd),
        time_budget_s=P["inverse_budget_s"],
        truth=truth,
        # the captures are path-traced to depth 12: at depth 4 the shadowed texels lose their
        # 3rd+ bounces and come out 7–12 % too bright in R (red brick) in the courtyard
        max_depth=P["inverse_max_depth"],
    )


def albedo_inverse_gi(scene, L, gb: GBuffers, sh: Shadows, common: dict, P: dict):
    """Inverse GI (``ratio``) with the profile's samples and iterations."""
    return inverse_gi(
        scene,
        L,
        gb.env,
        sun_visibility=sh.env_footprint,
        method="ratio",
        spp=P["inverse_spp"],
        iterations=P["inverse_iterations"],
        **common,
    )


def albedo_inverse_gi_adam(scene, L, gb: GBuffers, common: dict) -> InverseGIResult:
    """The ``prb`` + Adam inverse GI with the same inputs, for comparison."""
    return inverse_gi(scene, L, gb.env, method="adam", spp=8, iterations=200, lr=0.15, **common)


def surface_means(scene: Scene, gb: GBuffers, inv: InverseGIResult) -> dict:
    """``{surface: RGB}`` mean inverse-GI albedo: the bounce light's albedo (``b``, ``c``)."""
    g = gb.env
    rho = np.where(gb.env_diffuse[..., None] | ~g.sky[..., None], inv.rho, np.nan)
    return O.surface_albedo_means(scene, g, rho)


def albedo_json(gb: GBuffers, nv: NaiveAlbedo, inv: InverseGIResult, means: dict) -> dict:
    """``offline.json: albedo`` without the scores against a true albedo."""
    return {
        "naive": {"unreliable_texels": int((gb.env_diffuse & ~nv.reliable).sum())},
        "inverse_gi": {
            "seconds": round(inv.seconds, 3),
            "iterations": inv.iterations,
            "method": inv.method,
            "clipped_at_1_texels": inv.clipped_at_1,
            "unlit_texels": inv.unlit,
            "unseen_surfaces": inv.unseen,
            "surface_mean": means,
        },
    }


# --------------------------------------------------------------------------- sky weight, bounce


@dataclass(frozen=True)
class SkyWeight:
    """One sky's weight ``c`` ``(H, W, 3)``: ``V`` visibility only, ``gt`` path-traced and
    filtered (``gt_raw`` unfiltered), ``fast`` the env-map radiosity, ``camera`` ``(h, w, 3)``;
    ``stats`` its ``offline.json: sky_weight.<sky>`` entry."""

    V: np.ndarray
    gt: np.ndarray
    gt_raw: np.ndarray
    fast: np.ndarray
    camera: np.ndarray | None
    stats: dict


def _sky_weight(scene, mscene, gb: GBuffers, means, shp, P, env_filter) -> SkyWeight:
    g = gb.env
    t0 = time.perf_counter()
    V = O.sky_visibility(mscene, g, sky_shape=shp, rays=P["c_fast_rays"] * 4)
    tV = time.perf_counter() - t0
    t0 = time.perf_counter()
    c_gt, c_se = O.sky_weight_path_traced(scene, g, means, sky_shape=shp, spp=P["c_gt_spp"])
    c_gt_s = env_filter(c_gt)
    t_gt = time.perf_counter() - t0
    t0 = time.perf_counter()
    fast = O.sky_weight_fast(
        mscene,
        scene,
        g,
        gb.far,
        means,
        sky_shape=shp,
        rays=P["c_fast_rays"],
        query=gb.camera,
        query_rays=P["c_fast_rays"],
        visibility=V,
        env_filter=env_filter,
    )
    c_fast, c_cam = fast if gb.camera is not None else (fast, None)
    t_fast = time.perf_counter() - t0 + tV  # the fast method includes its visibility
    m = ~g.sky
    stats = {
        "visibility_seconds": round(tV, 3),
        "gt_seconds": round(t_gt, 3),
        "fast_seconds": round(t_fast, 3),
        "gt_spp": P["c_gt_spp"],
        "gt_standard_error_mean": float(c_se[m].mean()),
        "fast_vs_gt_mean_abs_error": float(np.abs(c_fast - c_gt_s)[m].mean()),
        "fast_vs_gt_raw_mean_abs_error": float(np.abs(c_fast - c_gt)[m].mean()),
        "visibility_vs_gt_mean_abs_error": float(np.abs(V - c_gt_s)[m].mean()),
        "mean_c": float(c_gt_s[m].mean()),
        "mean_visibility": float(V[m].mean()),
    }
    return SkyWeight(V=V, gt=c_gt_s, gt_raw=c_gt, fast=c_fast, camera=c_cam, stats=stats)


@dataclass(frozen=True)
class SkyWeights:
    """The sky weight for the ``uniform`` dome (the paper's) and the capture's ``sky_shape``."""

    uniform: SkyWeight
    sky_shape: SkyWeight

    def to_json(self) -> dict:
        rep = {"uniform": self.uniform.stats, "sky_shape": self.sky_shape.stats}
        rep["fast_vs_gt_mean_abs_error"] = self.uniform.stats["fast_vs_gt_mean_abs_error"]
        return rep


def sky_weights(scene, mscene, gb: GBuffers, means: dict, sky_: Sky, P: dict) -> SkyWeights:
    """``c`` path-traced (reference) and fast, for the uniform dome and the capture's sky."""
    env_filter = EdgeAwareFilter.for_gbuffer(gb.env)  # one guide for every env-map c estimate
    return SkyWeights(
        uniform=_sky_weight(scene, mscene, gb, means, None, P, env_filter),
        sky_shape=_sky_weight(scene, mscene, gb, means, sky_.shape, P, env_filter),
    )


@dataclass(frozen=True)
class SunBounce:
    """The sun-bounce basis ``b(l)``: ``env`` ``(H, W, 3)``, ``camera`` ``(h, w, 3)`` (filtered),
    ``standard_error`` the env map's raw mean standard error."""

    env: np.ndarray
    camera: np.ndarray | None
    standard_error: float

    def to_json(self, gb: GBuffers, P: dict) -> dict:
        return {
            "mean_env": float(self.env[~gb.env.sky].mean()),
            "standard_error_raw": self.standard_error,
            "spp": P["b_spp"],
        }


def sun_bounce(scene, gb: GBuffers, means: dict, l, sh: Shadows, P: dict) -> SunBounce:
    """Irradiance by interreflection of a unit sun from ``l``, path traced and filtered."""
    g, gc = gb.env, gb.camera
    b, se = O.sun_bounce_basis(scene, g, means, l, spp=P["b_spp"])
    b_s = EdgeAwareFilter.for_gbuffer(g, s=sh.env_fractional)(b)
    bc_s = None
    if gc is not None:
        bc, _ = O.sun_bounce_basis(scene, gc, means, l, spp=P["b_camera_spp"], seed=5)
        bc_s = EdgeAwareFilter.for_gbuffer(gc, s=sh.camera_fractional)(bc)
    return SunBounce(b_s, bc_s, float(se[~g.sky].mean()))


# --------------------------------------------------------------------------- normals, camera


@dataclass(frozen=True)
class Normals:
    """The paper's two-pass OpenGL normal map and its mean angle (°) to the ray-cast normals
    over the ``non_edge_fraction`` of texels away from surface edges."""

    map: NormalMap
    mean_angle_deg: float
    non_edge_fraction: float

    def to_json(self) -> dict:
        return {
            "two_pass_mean_angle_deg": self.mean_angle_deg,
            "non_edge_fraction": self.non_edge_fraction,
            "two_pass_seconds": round(self.map.seconds, 3),
        }


def normals(scene: Scene, gb: GBuffers) -> Normals:
    """The two-pass normal map, checked against the ray-cast normals."""
    g = gb.env
    H, W = g.shape
    nm = two_pass_normal_envmap(scene, H, W)
    ok = O.non_edge_mask(np.where(g.sky, -1, g.surface_id)) & ~g.sky
    a, b = nm.normal[ok].astype(np.float64), g.normal[ok].astype(np.float64)
    ang = np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b), axis=1), np.sum(a * b, 1)))
    return Normals(nm, float(ang.mean()), float(ok.mean()))


def albedo_textures(scene: Scene, gb: GBuffers, rho: np.ndarray, means: dict, size: int):
    """Each surface's ``size``² albedo texture in its UV space (:mod:`.uv_albedo`)."""
    return tuple(surface_texture(scene, k, rho, gb.far, means[s.name], size)
                 for k, s in enumerate(scene.surfaces))  # fmt: skip


def camera_albedo(scene: Scene, gb: GBuffers, rho: np.ndarray, means: dict) -> np.ndarray | None:
    """The albedo env map looked up at the camera's pixels ``(h, w, 3)``; a surface's mean
    where a texel has none (``None`` without a camera)."""
    if gb.camera is None:
        return None
    g = gb.env
    fallback = np.array([means[s.name] for s in scene.surfaces])
    rho_filled = np.where(np.isfinite(rho), rho, fallback[np.maximum(g.surface_id, 0)])
    return O.lookup_envmap_at(scene, gb.camera, rho_filled, gb.far, fallback)


# --------------------------------------------------------------------------- the written maps


@dataclass(frozen=True)
class OfflineMaps:
    """Every step's result of one run, for the maps written (:func:`write_maps`)."""

    L: np.ndarray
    gb: GBuffers
    sky: Sky
    shadows: Shadows
    naive: NaiveAlbedo
    inverse_gi: InverseGIResult
    sky_weights: SkyWeights
    sun_bounce: SunBounce
    normals: Normals
    camera_albedo: np.ndarray | None
    truth: np.ndarray | None = None
    textures: tuple[SurfaceTexture, ...] = ()

    def arrays(self) -> dict[str, np.ndarray]:
        """``{file stem: map}`` of the EXR maps (docs/OFFLINE.md)."""
        g, gc, sh, cw = self.gb.env, self.gb.camera, self.shadows, self.sky_weights
        out = {
            "capture_sky_only": self.sky.L_nosun,
            "sky_completed": self.sky.L_sky,
            "envmap_position": np.nan_to_num(g.position),
            "envmap_normal": g.normal,
            "envmap_normal_two_pass": self.normals.map.normal,
            "envmap_distance": np.where(g.sky, 0, g.distance),
            "envmap_surface_id": g.surface_id.astype(np.float32),
            "envmap_shadow": sh.env,
            "envmap_shadow_fractional": sh.env_fractional,
            "envmap_shadow_footprint": sh.env_footprint,
            "albedo_naive": np.where(self.naive.reliable[..., None], self.naive.rho, 0.0),
            "albedo_inverse_gi": np.nan_to_num(self.inverse_gi.rho),
            "sky_visibility": cw.uniform.V,
            "sky_weight_gt": cw.uniform.gt,
            "sky_weight_fast": cw.uniform.fast,
            "sky_weight_shape_gt": cw.sky_shape.gt,
            "sky_weight_shape_fast": cw.sky_shape.fast,
            "sun_bounce": self.sun_bounce.env,
        }
        if gc is not None:
            out |= self._camera_arrays()
        if self.truth is not None:
            out["albedo_truth"] = self.truth
        return out

    def _camera_arrays(self) -> dict[str, np.ndarray]:
        gc, sh, cw = self.gb.camera, self.shadows, self.sky_weights
        return {
            "camera_position": np.nan_to_num(gc.position),
            "camera_normal": gc.normal,
            "camera_surface_id": gc.surface_id.astype(np.float32),
            "camera_diffuse": self.gb.camera_diffuse.astype(np.float32),
            "camera_albedo": self.camera_albedo,
            "camera_sky_weight": cw.uniform.camera,
            "camera_sky_weight_shape": cw.sky_shape.camera,
            "camera_shadow": sh.camera,
            "camera_shadow_fractional": sh.camera_fractional,
            "camera_sun_bounce": self.sun_bounce.camera,
        }


def write_maps(out: Path, maps: OfflineMaps, *, title: str) -> list[str]:
    """Write the EXR maps, ``contact_sheet.png`` and ``camera_albedo.png`` into ``out``;
    returns the sorted names of the EXR and PNG files there."""
    for name, img in maps.arrays().items():
        write_exr(out / f"{name}.exr", np.nan_to_num(np.asarray(img, np.float32), nan=0.0))
    cw = maps.sky_weights
    contact_sheet(
        out / "contact_sheet.png",
        [
            ("capture", to_display(maps.L)),
            ("sky only, completed", to_display(maps.sky.L_sky)),
            ("albedo: naive", to_display(np.nan_to_num(maps.naive.rho), exposure=1.0)),
            ("albedo: inverse GI", to_display(np.nan_to_num(maps.inverse_gi.rho), exposure=1.0)),
            ("sky weight c (path traced)", cw.uniform.gt[..., 1]),
            ("sky weight c (fast)", cw.uniform.fast[..., 1]),
            ("shadow s(l)", maps.shadows.env),
            ("sun bounce b(l)", maps.sun_bounce.env[..., 1]),
            ("normals (two-pass GL)", normals_to_display(maps.normals.map.normal)),
        ],
        title=title,
    )
    if maps.camera_albedo is not None:
        write_png(out / "camera_albedo.png", to_display(maps.camera_albedo, exposure=1.0))
    extra = write_textures(out, list(maps.textures)) if maps.textures else []
    names = (p.name for p in out.iterdir() if p.suffix in (".exr", ".png"))
    return sorted([n for n in names if not n.startswith(".")] + extra)
