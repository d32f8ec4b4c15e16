"""Albedo env maps from an HDR capture: the paper's division, and inverse global illumination.

Both estimate ``ρ`` per env-map texel (the *env-map parameterisation*: texel ``p`` holds the
albedo of the surface point seen through it from the capture point).

* **Naive division** (Jensen et al. 2006): ``ρ = π·L / (c·Pa + s·Pd·max(n·l, 0))`` with the
  capture-time sky irradiance ``Pa``, sun irradiance ``Pd``, sky weight ``c`` (here: sky
  visibility, no interreflection) and sun visibility ``s``. Where the denominator is below a
  floor (``denominator_floor`` of ``Pa``) the texel is marked unreliable and not divided.
* **Inverse GI with Dr.Jit**: a Mitsuba scene of the real model whose diffuse BSDF looks ``ρ`` up
  in the albedo env map by the direction from the capture point (:class:`EnvmapAlbedoBSDF`),
  lit by the capture's own sky and sun (its sky texels as an ``envmap`` emitter), rendered by an
  equirect sensor at the capture point and fitted to the capture — interreflection included.
  ``method="adam"``: ``prb`` gradients, Adam, a fresh seed each iteration, clamped to [0, 1]
  (Nimier-David et al. 2020, "Radiative backpropagation"). ``method="ratio"``: the multiplicative
  fixed point ``ρ ← clamp(ρ · L_capture / L_rendered(ρ))`` (the classic inverse-radiosity
  update; each step one forward render), which converges in a few iterations because
  interreflection is a small part of the irradiance.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ibl_dr.core.conventions import check_equirect_shape
from ibl_dr.mitsuba import build as MS
from ibl_dr.mitsuba import wrappers as R
from ibl_dr.mitsuba.build import sun_emitter_dict
from ibl_dr.offline.filters import EdgeAwareFilter
from ibl_dr.offline.transport import footprint_distance_range
from ibl_dr.scene.spec import surface_mesh

EPS = 1e-6


# --------------------------------------------------------------------------- naive division


@dataclass(frozen=True)
class NaiveAlbedo:
    """``rho`` ``(H, W, 3)`` (NaN where not estimable), ``reliable`` ``(H, W)`` bool,
    ``denominator`` ``(H, W, 3)`` the modelled irradiance ``c·Pa + s·Pd·max(n·l, 0)``."""

    rho: np.ndarray
    reliable: np.ndarray
    denominator: np.ndarray


def naive_albedo(
    L: np.ndarray,
    *,
    c: np.ndarray,
    s: np.ndarray,
    n_dot_l: np.ndarray,
    Pa: np.ndarray,
    Pd: np.ndarray,
    valid: np.ndarray,
    denominator_floor: float = 0.02,
) -> NaiveAlbedo:
    """The paper's division. ``L`` ``(H, W, 3)``; ``c``, ``s``, ``n_dot_l``, ``valid`` ``(H, W)``;
    ``Pa``, ``Pd`` RGB ``(3,)``. Texels where the denominator is below ``denominator_floor·Pa``
    (no sky and no sun reaches them) are not divided: ``rho`` is NaN there and ``reliable`` False
    — never a silent division by ~0."""
    Pa = np.asarray(Pa, dtype=np.float64)
    Pd = np.asarray(Pd, dtype=np.float64)
    den = c[..., None] * Pa + (s * np.maximum(n_dot_l, 0.0))[..., None] * Pd
    ok = valid & np.all(den > denominator_floor * np.maximum(Pa, EPS), axis=-1)
    rho = np.full(L.shape, np.nan)
    rho[ok] = np.pi * L[ok] / den[ok]
    return NaiveAlbedo(rho=rho, reliable=ok, denominator=den)


# --------------------------------------------------------------------------- the Dr.Jit model


class _EnvmapAlbedoMethods:
    """One-sided Lambertian BSDF whose albedo is texel ``p`` of an albedo env map, ``p`` the
    texel (nearest, in our equirect layout) through which the capture point sees ``si.p``.

    Where ``si.p`` lies behind what that texel shows (hidden from the capture point: farther
    than the farthest hit over the texel's footprint, ``dist``), the albedo of the point's
    own surface (``shape_fallbacks``: ``(ShapePtr, colour)`` pairs) or, for a surface with
    no fitted texel, the global ``fallback``. One instance is shared by every shape.

    The methods of ``EnvmapAlbedoBSDF``: a Python ``mi.BSDF`` subclass must derive from the
    ``mi.BSDF`` of the variant chosen at run time, and nanobind types take no mixin base, so
    :func:`_register_bsdf` makes the subclass from this namespace once per variant."""

    def __init__(self, props):
        mi = R.mi()
        dr = R.drjit()
        mi.BSDF.__init__(self, props)
        flags = mi.BSDFFlags.DiffuseReflection | mi.BSDFFlags.FrontSide
        self.m_components = [flags]
        self.m_flags = flags
        self.H = int(props["height"])
        self.W = int(props["width"])
        self.origin = mi.Point3f(props["origin"])
        self.data = mi.TensorXf(dr.full(mi.Float, 0.5, self.H * self.W * 3), (self.H, self.W, 3))
        self.dist = dr.full(mi.Float, -1.0, self.H * self.W)
        self.fallback = mi.Color3f(0.5)
        self.shape_fallbacks = []  # [(ShapePtr, Color3f)]: a hidden point's own surface

    def albedo(self, si, active):
        mi, dr = R.mi(), R.drjit()
        v = si.p - self.origin
        r = dr.norm(v)
        u = dr.atan2(v.x, -v.z) * dr.inv_two_pi
        u = u - dr.floor(u)
        th = dr.safe_acos(v.y / r) * dr.inv_pi
        col = mi.UInt32(dr.clip(dr.floor(u * self.W), 0, self.W - 1))
        row = mi.UInt32(dr.clip(dr.round(th * (self.H - 1)), 0, self.H - 1))
        idx = row * self.W + col
        # Seen from the capture point through this texel (not hidden behind what it
        # shows)? ``dist`` is the farthest hit over the texel's footprint.
        seen = r <= dr.gather(mi.Float, self.dist, idx, active) * 1.01 + 0.01
        rho = dr.gather(mi.Color3f, self.data.array, idx, active)
        fb = self.fallback
        for ptr, col in self.shape_fallbacks:
            fb = dr.select(si.shape == ptr, col, fb)
        return dr.select(seen, rho, fb)

    def sample(self, ctx, si, sample1, sample2, active):
        mi, dr = R.mi(), R.drjit()
        cos_i = mi.Frame3f.cos_theta(si.wi)
        active &= cos_i > 0
        bs = mi.BSDFSample3f()
        bs.wo = mi.warp.square_to_cosine_hemisphere(sample2)
        bs.pdf = mi.warp.square_to_cosine_hemisphere_pdf(bs.wo)
        bs.eta = 1.0
        bs.sampled_type = mi.UInt32(+mi.BSDFFlags.DiffuseReflection)
        bs.sampled_component = 0
        value = self.albedo(si, active)
        return bs, dr.select(active & (bs.pdf > 0), value, mi.Color3f(0))

    def eval(self, ctx, si, wo, active):
        mi, dr = R.mi(), R.drjit()
        cos_i = mi.Frame3f.cos_theta(si.wi)
        cos_o = mi.Frame3f.cos_theta(wo)
        value = self.albedo(si, active) * dr.inv_pi * cos_o
        return dr.select((cos_i > 0) & (cos_o > 0), value, mi.Color3f(0))

    def pdf(self, ctx, si, wo, active):
        mi, dr = R.mi(), R.drjit()
        cos_i = mi.Frame3f.cos_theta(si.wi)
        cos_o = mi.Frame3f.cos_theta(wo)
        pdf = mi.warp.square_to_cosine_hemisphere_pdf(wo)
        return dr.select((cos_i > 0) & (cos_o > 0), pdf, 0.0)

    def eval_pdf(self, ctx, si, wo, active):
        return self.eval(ctx, si, wo, active), self.pdf(ctx, si, wo, active)

    def eval_diffuse_reflectance(self, si, active):
        return self.albedo(si, active)

    def traverse(self, callback):
        callback.put("data", self.data, R.mi().ParamFlags.Differentiable)

    def parameters_changed(self, keys):
        pass

    def to_string(self):
        return f"EnvmapAlbedoBSDF[{self.W}x{self.H}]"


def _register_bsdf():
    """Register ``ibl_dr_envmap_albedo`` (``EnvmapAlbedoBSDF``) for the active variant."""
    mi = R.mi()
    if getattr(mi, "_ibl_dr_envmap_albedo", None) == mi.variant():
        return
    skip = ("__dict__", "__weakref__", "__module__")
    ns = {k: v for k, v in vars(_EnvmapAlbedoMethods).items() if k not in skip}
    cls = type("EnvmapAlbedoBSDF", (mi.BSDF,), ns)
    mi.register_bsdf("ibl_dr_envmap_albedo", lambda props: cls(props))
    mi._ibl_dr_envmap_albedo = mi.variant()


@dataclass
class InverseGIResult:
    """``rho`` ``(H, W, 3)`` the albedo env map (NaN where no diffuse surface is seen),
    ``surface_mean`` per surface RGB (prior/fill for unseen surfaces), ``unseen`` surface names,
    ``history`` per iteration: ``iteration``, ``seconds``, ``mean_abs_change`` (mean |Δρ| over
    the fitted texels and channels since the previous iteration), ``loss`` (Adam) and, when a
    truth map is given, ``mean_abs_rel_error``.

    What the fit could not do, counted over the fitted texels (never repaired silently):
    ``clipped_at_1`` — a channel's fit asked for ρ > 1 (the capture is brighter than any diffuse
    surface under the modelled light: a saturated capture or a wrong model) and was clamped to 1;
    ``unlit`` — the capture shows light there but no modelled light reaches the texel, so nothing
    was divided and ρ kept its start value (ratio method only)."""

    rho: np.ndarray
    surface_mean: dict
    unseen: list
    history: list = field(default_factory=list)
    seconds: float = 0.0
    iterations: int = 0
    method: str = ""
    clipped_at_1: int = 0
    unlit: int = 0


def sky_emitter_map(L: np.ndarray, sky: np.ndarray) -> np.ndarray:
    """The capture's own lighting as a distant emitter: its sky texels (sun included), zero where
    the model is seen (that light is the model's own, re-created by path tracing)."""
    out = np.where(sky[..., None], L, 0.0)
    return np.maximum(out, 0.0).astype(np.float32)


def albedo_bsdf(scene, rho_env: np.ndarray, far: np.ndarray, *, fallback=(0.5, 0.5, 0.5)):
    """An :class:`EnvmapAlbedoBSDF` holding the albedo env map ``rho_env`` ``(H, W, 3)`` (NaN →
    ``fallback``) and the footprint's farthest hit ``far`` ``(H, W)`` (m; inf on sky)."""
    mi = R.mi()
    _register_bsdf()
    H, W = far.shape
    bsdf = mi.load_dict(
        {
            "type": "ibl_dr_envmap_albedo",
            "height": H,
            "width": W,
            "origin": mi.ScalarPoint3f(*scene.capture.position_m),
        }
    )
    bsdf.dist = mi.Float(R.aligned(np.where(np.isfinite(far), far, 3.0e38).ravel()))
    rho = np.where(np.isfinite(rho_env), rho_env, np.asarray(fallback, dtype=np.float64))
    bsdf.data = mi.TensorXf(R.aligned(rho))
    bsdf.fallback = mi.Color3f(*[float(x) for x in fallback])
    return bsdf


def albedo_scenes(scene, bsdf, lights: list[dict], *, sensor: dict | None = None) -> list:
    """One Mitsuba scene per light, all sharing the real surfaces with ``bsdf``."""

    mi = R.mi()
    meshes = [(s.name, surface_mesh(s)) for s in scene.surfaces]
    out = []
    for light in lights:
        d = {"type": "scene", "light": light}
        if sensor is not None:
            d["sensor"] = sensor
        d.update({name: MS.mesh_shape(m, name, bsdf) for name, m in meshes})
        out.append(mi.load_dict(d))
    return out


@dataclass(frozen=True)
class AlbedoEnv:
    """The albedo env map as the albedo of the real surfaces in a Mitsuba scene: the same
    :class:`EnvmapAlbedoBSDF` that inverse GI fits, so that bounce light (the sun-bounce basis
    ``b``, the shaped-sky weight ``c``) is reflected by the textured albedo the capture shows,
    points hidden from the capture point taking their own surface's mean.

    Per-surface constant albedos are a coarser stand-in: the light a point receives from a
    textured wall is ``∫ρ·L``, not ``ρ̄·∫L``, and a constant albedo is a texel-weighted mean,
    not the mean over the area that lights the point. On the embedded scenes the constants bias
    the red-channel ``Pa`` by +1.5–2 % (``b`` is a few % too small where red bricks light the
    ground), the textured map by < 0.7 % (``results/estimate.md``).

    ``rho`` ``(H, W, 3)`` the albedo env map (any value on sky texels: no point maps there);
    ``far`` ``(H, W)`` the footprint's farthest hit (m; inf on sky,
    :func:`ibl_dr.offline.transport.footprint_distance_range`); ``surface_id`` ``(H, W)`` int, −1 on
    sky."""

    rho: np.ndarray
    far: np.ndarray
    surface_id: np.ndarray

    def __post_init__(self):
        H, W = self.far.shape
        if self.rho.shape != (H, W, 3) or self.surface_id.shape != (H, W):
            raise ValueError(
                f"AlbedoEnv: rho {self.rho.shape}, far {self.far.shape} and surface_id "
                f"{self.surface_id.shape} must be (H, W, 3), (H, W), (H, W)"
            )

    def scene(self, scene, emitter: dict):
        """``(mi.Scene, bsdf)``: the real surfaces with this albedo, lit by ``emitter``. Keep
        ``bsdf`` (a Python plugin) referenced while the scene is in use."""
        mask = (self.surface_id >= 0) & np.all(np.isfinite(self.rho), axis=-1)
        bsdf = albedo_bsdf(scene, np.where(mask[..., None], self.rho, np.nan), self.far)
        (ms,) = albedo_scenes(scene, bsdf, [emitter])
        _set_fallbacks(bsdf, [ms], scene, self.rho, mask, self.surface_id)
        return ms, bsdf


def build_inverse_scenes(scene, gbuffer, L_sky: np.ndarray, *, spp: int, sun=None):
    """Mitsuba scenes of the real surfaces sharing one :class:`EnvmapAlbedoBSDF`, each with one
    light and an equirect sensor at the capture point: the sky (``envmap`` of ``L_sky``) and, when
    ``sun = (l, Pd_rgb)`` is given, the sun as a ``directional`` emitter in a scene of its own
    (then ``L_sky`` must not contain it). One light per scene keeps Mitsuba from choosing between
    them per sample, which would make the direct sun a coin flip (≈ 6 % noise at 256 spp); the
    renders add up. Returns ``(scenes, bsdf)``."""

    H, W = gbuffer.shape
    _, far = footprint_distance_range(scene, height=H, width=W)
    bsdf = albedo_bsdf(scene, np.full((H, W, 3), 0.5), far)
    lights = [R.envmap_emitter_dict(L_sky)]
    if sun is not None:
        lights.append(sun_emitter_dict(*sun))
    sensor = R.equirect_sensor_dict(scene.capture.position_m, H, W, spp=spp)
    return albedo_scenes(scene, bsdf, lights, sensor=sensor), bsdf


def smooth_irradiance(
    E: np.ndarray, *, surface_id, normal, distance, s, mask, radius: int = 3
) -> np.ndarray:
    """One application of :class:`EdgeAwareFilter` (see there)."""
    return EdgeAwareFilter(
        surface_id=surface_id, normal=normal, distance=distance, s=s, mask=mask, radius=radius
    )(E)


def _fallback(rho, mask):
    return np.median(rho[mask], axis=0) if mask.any() else np.full(3, 0.5)


def _set_fallbacks(bsdf, mscenes, scene, rho, mask, surface_id) -> None:
    """The albedo of points hidden from the capture point: their own surface's mean albedo over
    its fitted texels (the global median where a surface has none). A single global value made
    the hidden sides of a red car reflect grey light."""
    mi = R.mi()
    glob = _fallback(rho, mask)
    bsdf.fallback = mi.Color3f(*[float(x) for x in glob])
    names = [s.name for s in scene.surfaces]
    pairs = []
    for ms in mscenes:
        for shape in ms.shapes():
            k = names.index(shape.id()) if shape.id() in names else -1
            sel = mask & (surface_id == k)
            if k >= 0 and sel.any():
                col = np.mean(rho[sel], axis=0)
                pairs.append((mi.ShapePtr(shape), mi.Color3f(*[float(x) for x in col])))
    bsdf.shape_fallbacks = pairs


def _mare(rho, truth, mask):
    return float(np.mean(np.abs(rho[mask] - truth[mask]) / np.maximum(truth[mask], 1e-3)))


class _History:
    """The per-iteration record of a fit (:attr:`InverseGIResult.history`) and its clock."""

    def __init__(self, rho, fit_mask, *, truth, score_mask, progress, budget_s):
        self.t0 = time.perf_counter()
        self.rows: list = []
        self.prev = rho
        self.fit_mask, self.truth, self.progress, self.budget_s = (
            fit_mask,
            truth,
            progress,
            budget_s,
        )
        self.score_mask = score_mask if score_mask is not None else fit_mask

    def record(self, it: int, rho: np.ndarray, **extra) -> None:
        m = self.fit_mask
        h = {"iteration": it, "seconds": round(time.perf_counter() - self.t0, 3), **extra}
        h["mean_abs_change"] = float(np.abs(rho - self.prev)[m].mean()) if m.any() else 0.0
        self.prev = rho
        if self.truth is not None:
            h["mean_abs_rel_error"] = _mare(rho, self.truth, self.score_mask)
        self.rows.append(h)
        if self.progress:
            self.progress(h)

    def out_of_time(self) -> bool:
        return self.budget_s is not None and time.perf_counter() - self.t0 > self.budget_s


@dataclass(frozen=True)
class _Problem:
    """What both fitting methods share: the scenes with their shared BSDF, the capture
    ``target`` on the fitted texels, the sampling settings."""

    scene: object
    gbuffer: object
    fit_mask: np.ndarray
    target: np.ndarray
    mscenes: list
    bsdf: object
    spp: int
    max_depth: int
    seed: int

    def set_fallbacks(self, rho: np.ndarray) -> None:
        _set_fallbacks(
            self.bsdf, self.mscenes, self.scene, rho, self.fit_mask, self.gbuffer.surface_id
        )

    def set_rho(self, rho: np.ndarray) -> None:
        self.bsdf.data = R.mi().TensorXf(np.ascontiguousarray(rho, dtype=np.float32))
        self.set_fallbacks(rho)


def _fit_ratio(pb: _Problem, rho, hist: _History, iterations: int, smooth):
    """The inverse-radiosity fixed point; ``(rho, clipped, unlit)``.

    Each render gives, per texel, I = ρ·Ē/π exactly in ρ of that texel (nearest lookup), so
    Ē/π ≈ I/ρ. Averaging those irradiance estimates over iterations (weight k: later ones see
    a better albedo for the bounces) lets the noise average out, which a plain ρ ← ρ·L/I update
    would not."""
    mi = R.mi()
    integrator = mi.load_dict({"type": "path", "max_depth": pb.max_depth})
    fit_mask, target = pb.fit_mask, pb.target
    clipped = unlit = 0
    E_sum = np.zeros_like(rho)
    w_sum = 0.0
    for it in range(1, iterations + 1):
        img = sum(
            np.array(
                mi.render(ms, integrator=integrator, spp=pb.spp, seed=pb.seed + it),
                dtype=np.float64,
            )[..., :3]
            for ms in pb.mscenes
        )
        ok = fit_mask[..., None] & (rho > 1e-4)
        # weight k − 1 after the first step: the first render's bounces saw the start value
        w = 1.0 if it == 1 else float(it - 1)
        if it == 2:
            E_sum[:], w_sum = 0.0, 0.0
        E_sum += w * np.where(ok, img / np.maximum(rho, 1e-4), 0.0)
        w_sum += w
        E_bar = E_sum / w_sum
        if smooth is not None:
            E_bar = smooth(E_bar)
        lit = E_bar > 1e-10  # no light reaches these texels: they carry no information
        wanted = target / np.where(lit, E_bar, 1.0)
        fit = fit_mask[..., None] & lit
        clipped = int(np.count_nonzero(np.any(fit & (wanted > 1.0), axis=-1)))
        unlit = int(np.count_nonzero(np.any(fit_mask[..., None] & ~lit & (target > 0), -1)))
        rho = np.where(fit, np.clip(wanted, 0.0, 1.0), rho)
        pb.set_rho(rho)
        hist.record(it, rho)
        if hist.out_of_time():
            break
    return rho, clipped, unlit


def _fit_adam(pb: _Problem, rho, hist: _History, iterations: int, lr: float):
    """Adam on the log-albedo θ (ρ = clamp(e^θ, 0, 1)): its steps are relative, so shadowed
    texels that start far too bright (naive division) come down as fast as lit ones;
    ``(rho, clipped)``."""
    mi, dr = R.mi(), R.drjit()
    integrator = mi.load_dict({"type": "prb", "max_depth": pb.max_depth})
    params = [mi.traverse(ms) for ms in pb.mscenes]
    key = next(k for k in params[0].keys() if k.endswith("bsdf.data"))
    clipped = 0
    opt = mi.ad.Adam(lr=lr)
    opt["theta"] = mi.TensorXf(np.log(np.clip(rho, 1e-3, 1.0)).astype(np.float32))
    m3 = np.repeat(pb.fit_mask[..., None], 3, axis=2)
    w = np.where(m3, 1.0 / np.maximum(pb.target, 1e-4), 0.0) / max(int(m3.sum()), 1)
    ref = mi.TensorXf(pb.target.astype(np.float32))
    wt = mi.TensorXf(np.sqrt(w).astype(np.float32))
    for it in range(1, iterations + 1):
        rho_t = dr.clip(dr.exp(opt["theta"]), 0.0, 1.0)
        for p in params:
            p[key] = rho_t
            p.update()
        img = sum(
            mi.render(
                ms,
                p,
                integrator=integrator,
                spp=pb.spp,
                seed=pb.seed + it,
                seed_grad=pb.seed + 7919 * it,
            )
            for ms, p in zip(pb.mscenes, params, strict=True)
        )
        loss = dr.sum(dr.square((img[..., :3] - ref) * wt), axis=None)
        dr.backward(loss)
        opt.step()
        opt["theta"] = dr.minimum(opt["theta"], 0.0)  # ρ ≤ 1
        theta = np.array(opt["theta"], dtype=np.float64)
        rho = np.clip(np.exp(theta), 0.0, 1.0)
        clipped = int(np.count_nonzero(np.any(m3 & (theta >= 0.0), axis=-1)))
        pb.set_fallbacks(rho)
        hist.record(it, rho, loss=float(np.array(loss).ravel()[0]))
        if hist.out_of_time():
            break
    return rho, clipped


def _surface_medians(scene, gbuffer, fit_mask, rho) -> tuple[dict, list]:
    """``({surface: RGB median over its fitted texels, or its prior}, unseen surface names)``."""
    means, unseen = {}, []
    for k, srf in enumerate(scene.surfaces):
        sel = fit_mask & (gbuffer.surface_id == k)
        if sel.any():
            means[srf.name] = np.median(rho[sel], axis=0).tolist()
        else:
            unseen.append(srf.name)
            means[srf.name] = list(srf.albedo_prior) if srf.albedo_prior else None
    return means, unseen


def inverse_gi(
    scene,
    L: np.ndarray,
    gbuffer,
    *,
    fit_mask: np.ndarray,
    rho_init: np.ndarray,
    L_sky: np.ndarray | None = None,
    sun: tuple | None = None,
    sun_visibility: np.ndarray | None = None,
    smooth_radius: int = 3,
    method: str = "ratio",
    iterations: int | None = None,
    spp: int = 16,
    max_depth: int = 4,
    lr: float = 0.02,
    truth: np.ndarray | None = None,
    score_mask: np.ndarray | None = None,
    time_budget_s: float | None = None,
    seed: int = 0,
    progress=None,
) -> InverseGIResult:
    """Fit the albedo env map so that a path-traced equirect view from the capture point matches
    the capture ``L`` ``(H, W, 3)`` on ``fit_mask`` ``(H, W)`` texels (diffuse surfaces).

    ``rho_init`` ``(H, W, 3)``: start (e.g. the naive estimate; NaN → 0.5). Lighting: ``L_sky``
    (default: the capture's own sky texels, :func:`sky_emitter_map`; better: the completed sky
    of :func:`ibl_dr.offline.sky.complete_sky`) and, optionally, ``sun = (l, Pd)`` as a directional
    emitter with the sun removed from ``L_sky`` — far less noise than a one-texel sun in the
    env map. ``truth`` and ``score_mask`` only score the iterations (the error curve); they
    never steer the fit."""
    check_equirect_shape(*L.shape[:2], name="capture")
    if method not in ("ratio", "adam"):
        raise ValueError(f"inverse_gi: method must be 'ratio' or 'adam', got {method!r}")
    iterations = iterations or (6 if method == "ratio" else 80)
    rho = np.clip(np.nan_to_num(rho_init, nan=0.5), 0.0, 1.0)
    if L_sky is None:
        L_sky = sky_emitter_map(L, gbuffer.sky)
    mscenes, bsdf = build_inverse_scenes(scene, gbuffer, L_sky, spp=spp, sun=sun)
    target = np.where(fit_mask[..., None], L, 0.0)
    pb = _Problem(scene, gbuffer, fit_mask, target, mscenes, bsdf, spp, max_depth, seed)
    hist = _History(
        rho, fit_mask, truth=truth, score_mask=score_mask, progress=progress,
        budget_s=time_budget_s,
    )  # fmt: skip
    pb.set_rho(rho)
    hist.record(0, rho)
    unlit = 0
    if method == "ratio":
        smooth = None
        if smooth_radius > 0:
            smooth = EdgeAwareFilter.for_gbuffer(
                gbuffer, s=sun_visibility, mask=fit_mask, radius=smooth_radius
            )
        rho, clipped, unlit = _fit_ratio(pb, rho, hist, iterations, smooth)
    else:
        rho, clipped = _fit_adam(pb, rho, hist, iterations, lr)
    means, unseen = _surface_medians(scene, gbuffer, fit_mask, rho)
    return InverseGIResult(
        rho=np.where(fit_mask[..., None], rho, np.nan),
        surface_mean=means,
        unseen=unseen,
        history=hist.rows,
        seconds=time.perf_counter() - hist.t0,
        iterations=hist.rows[-1]["iteration"],
        method=method,
        clipped_at_1=clipped,
        unlit=unlit,
    )
