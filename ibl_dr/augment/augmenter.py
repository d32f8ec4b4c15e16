"""One augmented frame from a camera frame: estimate → relight basis → probes → render → composite.

The per-frame pipeline of Jensen et al. (GRAPP 2006) end to end for a single frame (replay
keeps these objects alive across frames): :class:`ibl_dr.perframe.estimator.FrameEstimator` for
``Pa``, ``Pd``; :class:`ibl_dr.lighting.relight.SunRelighter` for the frame's sun (cached per sun
direction); :class:`ibl_dr.lighting.volume.IrradianceVolume` on its linear basis;
:class:`ibl_dr.render.realtime.RealtimeRenderer`; :func:`ibl_dr.render.composite.composite` over the
frame.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ibl_dr.augment.lookahead import LookAhead
from ibl_dr.augment.planner import EffectPlanner
from ibl_dr.core.envmap import SH_Y00, sh9_irradiance
from ibl_dr.lighting import occlusion as OC
from ibl_dr.lighting import relight as RL
from ibl_dr.lighting import volume as V
from ibl_dr.lighting.occlusion import multi_bounce, object_self_occlusion
from ibl_dr.mitsuba import wrappers as R
from ibl_dr.mitsuba.build import sun_emitter_dict
from ibl_dr.offline import transport as O
from ibl_dr.offline.filters import EdgeAwareFilter
from ibl_dr.perframe.estimator import FrameEstimator
from ibl_dr.perframe.frame_io import Frame
from ibl_dr.render.frame import Lighting
from ibl_dr.render.realtime import FILL_THRESHOLD_DEG, RealtimeRenderer
from ibl_dr.scene.spec import ProbeRegion, virtual_mesh
from ibl_dr.scene.sun import SunPosition


@dataclass
class Augmented:
    """``hdr`` ``(H, W, 3)`` float32 linear radiance (the frame's unit), ``layer`` the rendered
    layer (:class:`~ibl_dr.render.composite.RenderResult`), ``result`` the estimate
    (:class:`~ibl_dr.perframe.estimator.FrameResult`), ``casters`` how each caster casts, ``ms`` per
    stage, ``plan`` the effect planner's :class:`~ibl_dr.augment.planner.Plan` (None without one),
    ``lighting`` the :class:`~ibl_dr.render.frame.Lighting` rendered, ``raw_estimate`` the
    frame's own estimate (before a temporal filter; ``result.estimate`` is what was used)."""

    hdr: np.ndarray
    layer: object
    result: object
    casters: list
    ms: dict
    plan: object = None
    lighting: object = None
    raw_estimate: object = None


#: How the real surfaces near the objects lose (and get back) ambient light
#: (:class:`Augmenter`'s ``occlusion``).
OCCLUSIONS = ("radiance", "uniform", None)

#: How the virtual objects lose (and get back) their own ambient light
#: (:class:`Augmenter`'s ``self_occlusion``).
SELF_OCCLUSIONS = ("radiance", "fit", None)

#: How the renderer gets the ambient (secondary) light of the virtual objects: the irradiance
#: volume (the paper's), one probe at the capture point for every point (distant IBL), or the
#: constant sky irradiance ``Pa`` for every point and normal (the basic Phong + ambient).
AMBIENTS = ("volume", "distant", "constant")


def _one_of(name: str, value, allowed, *, bools: bool = True):
    """``value`` checked against ``allowed`` (``True``/``False`` read as the first/None when
    ``bools``)."""
    if bools:
        value = {True: allowed[0], False: None}.get(value, value)
    if value not in allowed:
        alt = " (or a bool)" if bools else ""
        raise ValueError(f"Augmenter: {name} must be one of {allowed}{alt}, got {value!r}")
    return value


@dataclass(frozen=True)
class AugmentOptions:
    """The options of an :class:`Augmenter` (defaults: the study's default row).

    ``model``: the estimate's (``"3term"``, ``"2term"``); ``lookup``, ``darkening``: the
    renderer's (:class:`~ibl_dr.render.realtime.RealtimeRenderer`); ``plan``: decide the effects
    per frame (:mod:`ibl_dr.augment.planner`); ``occlusion``: the light the objects take from the
    real surfaces around them and give back, one of :data:`OCCLUSIONS` (True: ``"radiance"``,
    :class:`~ibl_dr.lighting.occlusion.LightExchange`; ``"uniform"``: the hidden share of the
    hemisphere; None/False: the paper's sun shadows alone); ``bounce_spp``: cosine rays per pixel
    of the camera sun bounce; ``ambient``: one of :data:`AMBIENTS`; ``M``: gather directions per
    probe; ``probe_spacing`` ``(3,)`` m or None for the scene's ``[probes]`` spacing;
    ``env_scale``: relight and gather an env map ``1/env_scale`` of the offline one;
    ``sun_threshold_deg``, ``smooth_threshold_deg``: how far (°) the sun moves before the per-sun
    maps, and their smooth path-traced terms, are rebuilt; ``supersample``: samples per side of a
    camera pixel; ``self_occlusion``: the objects' own occlusion of their ambient, one of
    :data:`SELF_OCCLUSIONS` (True: ``"radiance"``); ``sun_samples``: directions over the sun's
    disc for the objects' shadows (penumbrae); ``look_ahead``: make the per-sun maps of the frames
    to come beside the frame loop (:mod:`ibl_dr.augment.lookahead`); ``wait_for_maps``: a frame
    past a threshold whose maps are still being made ahead waits for them (the same frames
    whatever the machine's speed), False: it keeps the last maps until they are ready (a live
    camera; ``replay.csv`` records the sun of each frame's maps). Bools and numbers are
    normalised on creation."""

    model: str = "3term"
    lookup: str = "vertex"
    darkening: str = "normal"
    plan: bool = True
    occlusion: str | bool | None = "radiance"
    bounce_spp: int = 16
    ambient: str = "volume"
    M: int = 512
    probe_spacing: tuple | None = None
    env_scale: int = 1
    sun_threshold_deg: float = 0.5
    smooth_threshold_deg: float = 2.0
    supersample: int = 1
    self_occlusion: str | bool | None = "radiance"
    sun_samples: int = 1
    look_ahead: bool = True
    wait_for_maps: bool = True

    def __post_init__(self):
        norm = {
            "occlusion": _one_of("occlusion", self.occlusion, OCCLUSIONS),
            "self_occlusion": _one_of("self_occlusion", self.self_occlusion, SELF_OCCLUSIONS),
            "ambient": _one_of("ambient", self.ambient, AMBIENTS, bools=False),
            "probe_spacing": None
            if self.probe_spacing is None
            else tuple(map(float, self.probe_spacing)),
        }
        for k in ("bounce_spp", "M", "env_scale", "supersample", "sun_samples"):
            norm[k] = int(getattr(self, k))
        for k in ("sun_threshold_deg", "smooth_threshold_deg"):
            norm[k] = float(getattr(self, k))
        norm["look_ahead"] = bool(self.look_ahead)
        norm["wait_for_maps"] = bool(self.wait_for_maps)
        for k, v in norm.items():
            object.__setattr__(self, k, v)

    def replace(self, **changes) -> AugmentOptions:
        """These options with ``changes`` (field names; a TypeError names unknown ones)."""
        unknown = set(changes) - {f.name for f in dataclasses.fields(self)}
        if unknown:
            raise TypeError(f"Augmenter: unknown options {sorted(unknown)}")
        return dataclasses.replace(self, **changes)

    @classmethod
    def from_mapping(cls, options) -> AugmentOptions:
        """Options from a mapping of field names (a command line's or a file's)."""
        return cls().replace(**dict(options or {}))


def _lighting(e, l, coeffs, above_horizon: bool, plan) -> Lighting:
    """The frame's :class:`~ibl_dr.render.frame.Lighting`: the estimate ``e``, the sun ``l``,
    the probes' ``coeffs``, the effects as planned (all on, the sun if visible, without a
    plan)."""
    return Lighting(
        Pa=e.Pa,
        Pd=e.Pd,
        l=l,
        coeffs=coeffs,
        sun=(e.sun_visible and above_horizon) if plan is None else plan.sun,
        real_shadows=True if plan is None else plan.real_shadows,
        virtual_shadows=True if plan is None else plan.virtual_shadows,
    )


class Augmenter:
    """Holds the per-scene state (estimator, relighter, probe layout, effect planner, the
    objects' sky occlusion, renderer) of ``scene`` with the offline maps in ``offline_dir``;
    :meth:`frame` augments one frame. ``options``: an :class:`AugmentOptions` (default its
    defaults), with ``changes`` (its field names as keywords) applied; ``context``: an OpenGL
    context to draw in. :meth:`variant` makes an augmenter with other options that shares every
    part the change leaves alone (the accuracy–time study, :mod:`ibl_dr.cli.study`)."""

    def __init__(
        self,
        scene,
        offline_dir,
        options: AugmentOptions | None = None,
        *,
        context=None,
        _share: Augmenter | None = None,
        **changes,
    ):
        o = (options or AugmentOptions()).replace(**changes)
        for section in ("camera", "probes"):
            scene.require(section, "the augmented render")
        self.scene, self.offline_dir, self.options = scene, Path(offline_dir), o
        self.model, self.bounce_spp, self.ambient = o.model, o.bounce_spp, o.ambient
        self._parts = {}
        self._share = _share._parts if _share is not None else {}
        self._ctx = context if context is not None else (_share.context if _share else None)
        self._make_pipeline_parts()
        self.renderer = self._make_renderer()
        self.volume = self._distant_volume = None
        self._ground = None
        self._bounce_shown = None
        self._exchange_vertices = None
        self._exchange_terms = (None, None)  # (relight basis, its LightExchange.sun_terms)
        self._response = (None, None, None)  # (relight basis, sun fill, their ExchangeResponse)
        self._response_due = None  # (relight basis, sun fill) whose response the next frame builds
        self.linear_exchange = True
        self._derived = None  # Futures of a relight basis made ahead and of its derived terms
        self.ahead = None
        if o.look_ahead:  # one worker for every variant: they share the objects it computes on
            self._owns_ahead = "look_ahead" not in self._share
            self.ahead = self._part("look_ahead", (), lambda: LookAhead(scene.site))
        self.planner = None
        if o.plan:
            keys = ("env_scale", "M", "probe_spacing", "sun_threshold_deg")
            self.planner = self._part("planner", keys, self._make_planner)
        for cache in self._sun_caches():
            cache.wait = o.wait_for_maps
        del self._share

    def _sun_caches(self) -> list:
        """The per-sun caches a frame reads (:class:`~ibl_dr.offline.transport.SunMapCache`)."""
        caches = [self.estimator.cache, self.relighter.cache, self.renderer.fill_cache]
        caches += [self.bounce if self.model == "3term" else None]
        caches += [None if self.planner is None else self.planner.geometry]
        return [c for c in caches if c is not None]

    def _part(self, name, keys, make):
        """The part ``name``: the shared one (:meth:`variant`) if it was made with the same
        option values ``keys``, else ``make()``."""
        key = tuple(getattr(self.options, k) for k in keys)
        if name in self._share and self._share[name][0] == key:
            self._parts[name] = self._share[name]
        else:
            self._parts[name] = (key, make())
        return self._parts[name][1]

    def _make_pipeline_parts(self) -> None:
        """Estimator, env maps, relighter, probe layouts, camera G-buffer, the objects'
        occlusion and self-visibility, the filter and the camera bounce."""
        part, o = self._part, self.options
        T, S = "sun_threshold_deg", "smooth_threshold_deg"
        self.estimator = part("estimator", ("model", T, S), self._make_estimator)
        self.maps = part("maps", ("env_scale",), self._make_maps)
        self.relighter = part("relighter", ("model", "env_scale", T, S), self._make_relighter)
        self.layout = part("layout", ("env_scale", "M", "probe_spacing"), self._make_layout)
        self.distant = None
        if o.ambient == "distant":
            self.distant = part("distant", ("env_scale", "M"), self._make_distant)
        self.gcam = part("gcam", (), self._make_gcam)
        self._occ = part("occlusion", ("occlusion", "env_scale"), self._make_occlusion)
        self.exchange = self._occ if o.occlusion == "radiance" else None
        vis = part("self_visibility", ("self_occlusion",), self._make_self_visibility)
        self._vis = vis
        self._self_F, self._self_so = vis[0], vis[2]
        self._self_radiance = o.self_occlusion == "radiance"
        self._gfilter = part("gfilter", (), self._make_gfilter)
        self.bounce = part("bounce", ("model", "bounce_spp", S), self._make_bounce)

    def _make_renderer(self) -> RealtimeRenderer:
        o, occ, vis = self.options, self._occ, self._vis
        return RealtimeRenderer(
            self.scene,
            self.layout,
            lookup=o.lookup,
            darkening=o.darkening,
            sky_weight=self.estimator.maps.c_uniform,
            context=self._ctx,
            sky_occlusion=occ.ao if self.exchange is not None else occ,
            supersample=o.supersample,
            self_visibility=vis[0],
            self_sun_fill=vis[1],
            sun_samples=o.sun_samples,
        )

    @property
    def context(self):
        r"""The OpenGL context the renderer draws in (shared with :meth:`variant`\ s)."""
        return self.renderer.ctx

    def prepare_other_skies(self, l) -> None:
        """Make now what the estimate may switch to later (the CIE overcast sky's ``c`` at the
        samples and its relight basis for the sun ``l``), so that a live replay's frame never
        waits for them (:func:`ibl_dr.sequence.replay.replay`'s pre-roll)."""
        self.estimator.overcast_sky_weight()
        self.relighter.overcast(self.relighter.basis(l))

    def variant(self, **changes) -> Augmenter:
        """An augmenter with ``changes`` to the options (:class:`AugmentOptions` fields), sharing
        this one's OpenGL context and every part the changes do not touch. Close it apart."""
        return Augmenter(self.scene, self.offline_dir, self.options.replace(**changes), _share=self)

    # parts (each built once and shared by variants whose options it depends on agree)
    def _make_estimator(self):

        o = self.options
        return FrameEstimator(
            self.scene, self.offline_dir, model=o.model, threshold_deg=o.sun_threshold_deg,
            smooth_threshold_deg=o.smooth_threshold_deg,
        )  # fmt: skip

    def _make_maps(self):

        return RL.load_envmaps(self.offline_dir).downsampled(self.options.env_scale)

    def _make_relighter(self):

        o = self.options
        return RL.SunRelighter(
            self.scene, self.maps, model=o.model, threshold_deg=o.sun_threshold_deg,
            smooth_threshold_deg=o.smooth_threshold_deg,
        )  # fmt: skip

    def _region(self):

        r, spacing = self.scene.probes, self.options.probe_spacing
        return r if spacing is None else ProbeRegion(r.min_m, r.max_m, spacing)

    def _make_layout(self):
        return V.probe_layout(
            self.scene, self.maps.surface_id, self.relighter.far, region=self._region(),
            M=self.options.M, mscene=self.relighter.mscene,
        )  # fmt: skip

    def _make_distant(self):
        """One probe at the capture point (distant IBL: its light for every point)."""

        c = tuple(float(x) for x in self.scene.capture.position_m)
        return V.probe_layout(
            self.scene, self.maps.surface_id, self.relighter.far,
            region=ProbeRegion(c, c, (1.0, 1.0, 1.0)), M=self.options.M,
            mscene=self.relighter.mscene,
        )  # fmt: skip

    def _make_gcam(self):

        return O.camera_gbuffer(self.scene, mscene=self.relighter.mscene)

    def _make_occlusion(self):

        how = self.options.occlusion
        if how == "uniform":
            return OC.object_sky_occlusion(self.scene, camera_gbuffer=self.gcam)
        if how == "radiance":
            return OC.object_light_exchange(
                self.scene, self.layout, self.maps.surface_id, self.relighter.far,
                self.relighter.mscene, camera_gbuffer=self.gcam,
            )  # fmt: skip
        return None

    def _make_self_visibility(self):
        """(the renderer's ``self_visibility``, its ``self_sun_fill``, the
        :class:`~ibl_dr.lighting.occlusion.SelfOcclusion`); the radiance exchange gives the renderer
        no factor (it comes per frame as an offset, :meth:`_objects_ambient`)."""
        how = self.options.self_occlusion
        if how is None:
            return None, None, None

        so = object_self_occlusion(self.scene, surface_albedo=self.maps.surface_albedo)
        objs = self.scene.virtual_objects
        F = None
        if how == "fit":
            F = [multi_bounce(v, o.albedo) for v, o in zip(so.V, objs, strict=True)]
        return F, so.sun_fill, so

    def _make_gfilter(self):

        return EdgeAwareFilter.for_gbuffer(self.gcam)

    def _make_bounce(self):

        return O.SunMapCache(self._camera_bounce, threshold_deg=self.options.smooth_threshold_deg)

    def _make_planner(self):
        return EffectPlanner(
            self.scene, self.layout, mscene=self.relighter.mscene, camera_gbuffer=self.gcam,
            threshold_deg=self.options.sun_threshold_deg,
        )  # fmt: skip

    def frame(self, frame, when, *, temporal=None, dt_s: float = 0.0) -> Augmented:
        """Augment ``frame`` (a :class:`~ibl_dr.perframe.frame_io.Frame` or ``(H, W, 3)`` array)
        taken at ``when`` (ISO 8601, datetime or :class:`~ibl_dr.scene.sun.SunPosition`).
        ``temporal``: a :class:`~ibl_dr.perframe.temporal.TemporalFilter` the frame's estimate is
        folded into (``dt_s`` seconds after the previous frame) before it lights anything; the raw
        estimate is kept in :attr:`Augmented.raw_estimate`."""

        if not isinstance(frame, Frame):
            frame = Frame.from_array(frame)

        ms = {}
        sun = when if isinstance(when, SunPosition) else self.estimator.sun_at(when)
        t = time.perf_counter()
        rebuilt = False  # the per-sun maps first, all timed as such (the estimator's too)
        if sun.above_horizon:
            _, rebuilt = self.estimator.basis(sun.direction)
        l = sun.direction if sun.above_horizon else self.maps.l_capture
        basis = self.relighter.basis(self._relight_sun(l))
        t_maps = time.perf_counter() - t
        t = time.perf_counter()
        r = self.estimator.estimate(frame, sun)
        r = dataclasses.replace(r, basis_recomputed=rebuilt)
        raw = r.estimate
        if temporal is not None:
            r = dataclasses.replace(r, estimate=temporal.update(raw, dt_s))
        e = r.estimate
        ms["estimate"] = 1e3 * (time.perf_counter() - t)
        t = time.perf_counter() - t_maps
        basis = self._sun_maps(r, sun, l, basis)
        ms["sun_maps"] = 1e3 * (time.perf_counter() - t)
        plan = None
        if self.planner is not None:
            t = time.perf_counter()
            B = self.estimator.basis(l)[0] if sun.above_horizon else None
            plan = self.planner.plan(r, l, basis=B, sun_maps_recomputed=r.basis_recomputed)
            ms["plan"] = 1e3 * (time.perf_counter() - t)
        t = time.perf_counter()
        coeffs = self._ambient(e.Pa, e.Pd, None if plan is None else plan.probes)
        ms["probes"] = 1e3 * (time.perf_counter() - t)
        lit = _lighting(e, l, coeffs, sun.above_horizon, plan)
        if self.exchange is not None or self._self_radiance:
            t = time.perf_counter()
            self._occlusion(e, lit, coeffs, basis, l)
            ms["occlusion"] = 1e3 * (time.perf_counter() - t)
        t = time.perf_counter()
        res = self.renderer.render(lit)
        hdr = res.composite(frame.I)
        ms["render"] = 1e3 * (time.perf_counter() - t)
        self._look_ahead(sun)
        return Augmented(hdr=hdr, layer=res, result=r, casters=self.renderer.caster_log, ms=ms,
                         plan=plan, lighting=lit, raw_estimate=raw)  # fmt: skip

    def _relight_sun(self, l):
        """The sun to take the relight basis at: ``l``, or — not waiting for maps, the basis
        made ahead not yet derived (its source vector and light-exchange terms) — the cached
        basis's, until it is."""
        c, d = self.relighter.cache, self._derived
        if self.options.wait_for_maps or c.l is None or d is None or d[1].done():
            return l
        return l if c._within(np.asarray(l, np.float64), c.l) else c.l

    def _sun_maps(self, r, sun, l, basis):
        """The relight basis the frame's estimate ``r`` calls for (overcast when it found the
        sun hidden) set into the volumes, and the camera bounce of sun ``l`` into the renderer;
        returns the basis."""
        if r.sky_source.get("selected", "measured") != "measured":
            basis = self.relighter.overcast(basis)  # the sky the estimate found (sun hidden)
        source = None
        if self.volume is None or self.volume.basis is not basis:
            source = self._take_derived(basis)
        if self.volume is None:
            self.volume = V.IrradianceVolume(self.layout, basis, source=source)
        elif self.volume.basis is not basis:
            self.volume.set_basis(basis, source=source)
        if self.distant is not None:
            if self._distant_volume is None:
                self._distant_volume = V.IrradianceVolume(self.distant, basis)
            elif self._distant_volume.basis is not basis:
                self._distant_volume.set_basis(basis)
        if self.model == "3term" and sun.above_horizon:
            b = self.bounce.get(l)
            if b is not self._bounce_shown:  # a new sun (this augmenter's renderer)
                self.renderer.set_bounce(b)
                self._bounce_shown = b
        return basis

    def _occlusion(self, e, lit, coeffs, basis, l) -> None:
        """The objects' light exchange with the real surfaces (the renderer's sky occlusion)
        and with themselves (its ambient offset) for the frame's estimate ``e``: from the sun's
        :class:`~ibl_dr.lighting.occlusion.ExchangeResponse` (built once per sun and basis),
        or the direct way where it does not apply (another ambient than the volume's, a
        frame the response does not cover, :attr:`linear_exchange` off)."""
        Pd = np.asarray(e.Pd, np.float64) if lit.sun else np.zeros(3)
        resp = self._exchange_response(basis, l)
        got = None if resp is None else resp.at(e.Pa, Pd)
        if got is None:
            net, E, offset = self._exchange_parts(e.Pa, Pd, coeffs, basis, l)
            a = None if net is None else OC.occlusion_factor(net, E)
        else:
            a, offset = got
        if a is not None:
            self.renderer.set_sky_occlusion(a, self.exchange.pixels)
        self.renderer.set_ambient_offset(offset)

    def _exchange_response(self, basis, l):
        """The :class:`~ibl_dr.lighting.occlusion.ExchangeResponse` of relight ``basis`` and the
        objects' sun fill at ``l`` (the probes' ``A``, ``B`` at the objects' vertices as the
        coefficients per unit ``Pa`` and ``Pd``), kept while both are the same objects (they
        change when the sun has moved past their thresholds) and built at the second frame
        that has them (the first, often a switch of the per-sun maps, goes the direct way);
        None where it does not apply."""
        if (not self.linear_exchange or self.exchange is None or self.ambient != "volume"
                or self.volume.basis is not basis):  # fmt: skip
            return None
        fills = self.renderer.sun_fill(l) if self.renderer.self_sun_fill is not None else None
        if self._response[0] is not basis or self._response[1] is not fills:
            due = self._response_due
            if due is None or due[0] is not basis or due[1] is not fills:
                self._response_due = (basis, fills)  # built at the next frame: a switch frame
                return None  # pays the direct way, not the response's evaluations
            self._response_due = None
            if self._exchange_vertices is None:
                self._objects_ambient(self.volume.coeffs, np.zeros(3), l)  # the vertices' probes
            used = np.unique(np.concatenate([f.ravel() for f, _, _ in self._exchange_vertices]))
            AB = self.volume._basis_of(used)

            def parts(Pa, Pd, lit):  # unit Pa (Pd = 0): the A columns; unit Pd: the B ones
                unit = AB[..., 3:] if Pd[0] > 0 else AB[..., :3]
                return self._exchange_parts(Pa, Pd, unit, basis, l, lit=lit)

            self._response = (basis, fills, OC.ExchangeResponse.of(parts))
        return self._response[2]

    def _exchange_parts(self, Pa, Pd, coeffs, basis, l, *, lit=None):
        """``(net, E, offsets)`` of the light exchange for ``Pa``, ``Pd`` (``Pd`` 0 without
        sun) and the probes' ``coeffs``: the real surfaces' ``a = net/E``
        (:meth:`~ibl_dr.lighting.occlusion.LightExchange.occlusion_parts`; ``net``, ``E``
        None without the exchange) and per object its ambient offset; ``lit``: as there."""
        E_objects, offset = self._objects_ambient(coeffs, Pd, l)
        if self.exchange is None:
            return None, None, offset
        if self._ground is None and self._self_so is not None:
            self._ground = self.exchange.ground_link(self._self_so)
        if self._exchange_terms[0] is not basis:  # per sun: shadow rays from the hits
            source = self.volume.source if self.volume.basis is basis else None
            self._exchange_terms = (
                basis,
                self.exchange.sun_terms(basis, self.layout, source=source),
            )
        net, E = self.exchange.occlusion_parts(
            Pa, Pd, basis, self.layout,
            [E[u] for E, u in zip(E_objects, self.exchange.used, strict=True)],
            [o.albedo for o in self.scene.virtual_objects], ground=self._ground,
            terms=self._exchange_terms[1], lit=lit,
        )  # fmt: skip
        if self._ground is not None:
            lost = np.where(E > 0 if lit is None else lit, net, 0.0)
            ground = self.exchange.ambient_offset(self._ground, lost)
            offset = [o + g for o, g in zip(offset, ground, strict=True)]
        return net, E, offset

    def _objects_ambient(self, coeffs, Pd, l) -> tuple[list, list]:
        """Per object, the ambient irradiance ``(n_vertices, 3)`` of its vertices as the object
        pass shades them (read by the light exchange,
        :class:`ibl_dr.lighting.occlusion.LightExchange`), and the offset the renderer adds to its
        probe irradiance for it. The probes' SH at the vertex and its normal, ``E0``; with
        ``self_occlusion``: ``"fit"``: ``E0·F`` (its own occlusion factor), ``"radiance"``: the
        objects' radiance exchange
        (:meth:`ibl_dr.lighting.occlusion.SelfOcclusion.ambient_exchange`, then offset ``A − E0``);
        plus ``Pd`` times the sun fill
        (:meth:`ibl_dr.render.realtime.RealtimeRenderer.sun_fill`)."""

        if self._exchange_vertices is None:
            self._exchange_vertices = []
            for obj in self.scene.virtual_objects:
                m = virtual_mesh(obj)
                n = np.asarray(m.normals, np.float64)
                n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-30)
                w = V.trilinear_weights(self.layout, np.asarray(m.vertices, np.float64))
                self._exchange_vertices.append((w[0], w[1], n))
        # kept current with the sun even while it is hidden (Pd = 0): the frame it comes out
        # pays no shadow rays
        on = self.renderer.self_sun_fill is not None
        k = len(self._exchange_vertices)
        fills = self.renderer.sun_fill(l) if on else [None] * k
        sun = [np.zeros((len(n), 3)) if f is None else Pd * f for (_, _, n), f in
               zip(self._exchange_vertices, fills, strict=True)]  # fmt: skip
        L = [np.einsum("nj,njkc->nkc", w, coeffs[flat]) for flat, w, _ in self._exchange_vertices]
        E0 = [sh9_irradiance(c, n) for c, (_, _, n) in zip(L, self._exchange_vertices, strict=True)]
        if self._self_radiance:
            A = self._self_so.ambient_exchange(E0, L, sun)
            offset = [a - e for a, e in zip(A, E0, strict=True)]
        else:
            F = self._self_F or [None] * k
            A = [e if f is None else e * f for e, f in zip(E0, F, strict=True)]
            offset = [np.zeros_like(e) for e in E0]
        return [a + f for a, f in zip(A, sun, strict=True)], offset

    def _ambient(self, Pa, Pd, probes) -> np.ndarray:
        """The probe coefficients ``(P, 9, 3)`` the renderer gets for the frame's ``Pa``,
        ``Pd`` (:data:`AMBIENTS`); the volume itself is always updated (for its metrics)."""

        self.volume.update(Pa, Pd, probes=probes)
        if self.ambient == "volume":
            return self.volume.coeffs
        shape = self.volume.coeffs.shape
        if self.ambient == "distant":
            c = self._distant_volume.update(Pa, Pd)
            return np.broadcast_to(c[0], shape)
        # constant: E(n) = Pa for every normal: L00 Y00 Â0 = Pa, Â0 = π
        c = np.zeros(shape)
        c[:, 0, :] = np.asarray(Pa, np.float64) / (np.pi * SH_Y00)
        return c

    def _camera_bounce(self, l) -> np.ndarray:
        """The camera-space sun-bounce basis ``(H, W, 3)`` for sun ``l`` (Mitsuba,
        ``bounce_spp`` cosine rays per pixel off the albedo env map, edge-aware filtered), for
        the renderer's darkening; cached per sun direction (:attr:`bounce`)."""

        g = self.gcam
        m = ~g.sky
        ms, _bsdf = self.estimator.maps.albedo_env.scene(
            self.scene, sun_emitter_dict(l, (1.0, 1.0, 1.0))
        )
        b, _ = R.hemisphere_irradiance(
            ms, g.position[m].astype(np.float64), g.normal[m].astype(np.float64),
            spp=self.bounce_spp,
        )  # fmt: skip
        full = np.zeros((*g.shape, 3))
        full[m] = b
        return self._gfilter(full)

    def _look_ahead(self, sun: SunPosition) -> None:
        """After a frame: start the per-sun maps of the next frames' first sun past each cache's
        threshold (the estimate's samples, the relight basis and what the volume and the light
        exchange derive from it, the objects' sun fill, the camera bounce) on the look-ahead
        worker."""
        la = self.ahead
        if la is None or not la.observe(sun):
            return
        T = self.options.sun_threshold_deg
        self.estimator.cache.prefetch(la.submit, la.beyond(T))
        fut = self.relighter.cache.prefetch(la.submit, la.beyond(T))
        if fut is not None:
            self._derived = (fut, la.submit(self._derive, fut))
        if self.renderer.fill_cache is not None:
            self.renderer.fill_cache.prefetch(la.submit, la.beyond(FILL_THRESHOLD_DEG))
        if self.model == "3term":  # the camera bounce: smooth, path-traced
            self.bounce.prefetch(la.submit, la.beyond(self.options.smooth_threshold_deg))

    def _derive(self, fut):
        """``(basis, source vector, light-exchange sun terms)`` of the relight basis made ahead
        (``fut``'s), or None."""
        got = O.ahead_result(fut)
        if got is None:
            return None
        basis = got[1]
        source = V.lighting_source(self.layout, basis)
        terms = None if self.exchange is None else self.exchange.sun_terms(
            basis, self.layout, source=source
        )  # fmt: skip
        return basis, source, terms

    def _take_derived(self, basis):
        """The source vector of ``basis`` when it was made ahead (its light-exchange terms set
        too), else None; a derivation for a later basis is kept."""
        if self._derived is None or self.relighter.cache.pending:
            return None  # none, or for a sun still to come
        got, self._derived = O.ahead_result(self._derived[1]), None
        if got is None or got[0] is not basis:
            return None
        if got[2] is not None:
            self._exchange_terms = (basis, got[2])
        return got[1]

    def close(self) -> None:
        if self.ahead is not None and self._owns_ahead:
            self.ahead.close()
        self.renderer.close()

    def __enter__(self) -> Augmenter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
