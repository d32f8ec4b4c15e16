"""One augmented frame from a camera frame: estimate → relight basis → probes → render → composite.

The per-frame pipeline of Jensen et al. (GRAPP 2006) end to end for a single frame (replay
keeps these objects alive across frames): :class:`ibl_dr.perframe.FrameEstimator` for ``Pa``,
``Pd``; :class:`ibl_dr.relight.SunRelighter` for the frame's sun (cached per sun direction);
:class:`ibl_dr.volume.IrradianceVolume` on its linear basis; :class:`ibl_dr.render.realtime.
RealtimeRenderer`; :func:`ibl_dr.render.realtime.composite` over the frame.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np


@dataclass
class Augmented:
    """``hdr`` ``(H, W, 3)`` float32 linear radiance (the frame's unit), ``layer`` the rendered
    layer (:class:`~ibl_dr.render.realtime.RenderResult`), ``result`` the estimate
    (:class:`~ibl_dr.perframe.FrameResult`), ``casters`` how each caster casts, ``ms`` per
    stage, ``plan`` the effect planner's :class:`~ibl_dr.planner.Plan` (None without one),
    ``lighting`` the :class:`~ibl_dr.render.realtime.Lighting` rendered."""

    hdr: np.ndarray
    layer: object
    result: object
    casters: list
    ms: dict
    plan: object = None
    lighting: object = None


class Augmenter:
    """Holds the per-scene state (estimator, relighter, probe layout, effect planner, the
    objects' sky occlusion, renderer) of ``scene`` with the offline maps in ``offline_dir``;
    :meth:`frame` augments one frame. ``plan``: decide the effects per frame
    (:mod:`ibl_dr.planner`); ``occlusion``: darken the real scene where the objects hide the
    sky (:mod:`ibl_dr.occlusion`; beyond the paper)."""

    def __init__(
        self,
        scene,
        offline_dir,
        *,
        model: str = "3term",
        lookup: str = "vertex",
        darkening: str = "normal",
        context=None,
        plan: bool = True,
        occlusion: bool = True,
        bounce_spp: int = 32,
    ):
        from ibl_dr import offline as O
        from ibl_dr import relight as RL
        from ibl_dr import volume as V
        from ibl_dr.albedo import EdgeAwareFilter
        from ibl_dr.perframe import FrameEstimator
        from ibl_dr.render.realtime import RealtimeRenderer

        self.scene = scene
        off = Path(offline_dir)
        self.estimator = FrameEstimator(scene, off, model=model)
        self.maps = RL.load_envmaps(off)
        self.relighter = RL.SunRelighter(scene, self.maps, model=model)
        self.layout = V.probe_layout(
            scene, self.maps.surface_id, self.relighter.far, mscene=self.relighter.mscene
        )
        self.volume = None
        # one camera G-buffer of the real scene for the occlusion, the planner and the bounce
        self.gcam = O.camera_gbuffer(scene, mscene=self.relighter.mscene)
        ao = None
        if occlusion:
            from ibl_dr.occlusion import object_sky_occlusion

            ao = object_sky_occlusion(scene, camera_gbuffer=self.gcam)
        self.renderer = RealtimeRenderer(
            scene,
            self.layout,
            lookup=lookup,
            darkening=darkening,
            sky_weight=self.estimator.maps.c_uniform,
            context=context,
            sky_occlusion=ao,
        )
        self.model, self.bounce_spp = model, int(bounce_spp)
        self._gfilter = EdgeAwareFilter.for_gbuffer(self.gcam)
        self.bounce = O.SunMapCache(
            self._camera_bounce, threshold_deg=self.relighter.cache.threshold_deg
        )
        self.planner = None
        if plan:
            from ibl_dr.planner import EffectPlanner

            self.planner = EffectPlanner(
                scene, self.layout, mscene=self.relighter.mscene, camera_gbuffer=self.gcam
            )

    def frame(self, frame, when) -> Augmented:
        """Augment ``frame`` (a :class:`~ibl_dr.frame_io.Frame` or ``(H, W, 3)`` array) taken
        at ``when`` (ISO 8601, datetime or :class:`~ibl_dr.sun.SunPosition`)."""
        from ibl_dr import volume as V
        from ibl_dr.frame_io import Frame
        from ibl_dr.render.realtime import Lighting, composite

        if not isinstance(frame, Frame):
            frame = Frame.from_array(frame)
        ms = {}
        t = time.perf_counter()
        r = self.estimator.estimate(frame, when)
        e = r.estimate
        ms["estimate"] = 1e3 * (time.perf_counter() - t)
        t = time.perf_counter()
        sun = r.sun
        l = sun.direction if sun.above_horizon else self.maps.l_capture
        basis = self.relighter.basis(l)
        if self.volume is None:
            self.volume = V.IrradianceVolume(self.layout, basis)
        elif self.volume.basis is not basis:
            self.volume.set_basis(basis)
        if self.model == "3term" and sun.above_horizon:
            misses = self.bounce.misses
            b = self.bounce.get(l)
            if self.bounce.misses > misses:
                self.renderer.set_bounce(b)
        ms["sun_maps"] = 1e3 * (time.perf_counter() - t)
        plan = None
        if self.planner is not None:
            t = time.perf_counter()
            B = self.estimator.basis(l)[0] if sun.above_horizon else None
            plan = self.planner.plan(r, l, basis=B, sun_maps_recomputed=r.basis_recomputed)
            ms["plan"] = 1e3 * (time.perf_counter() - t)
        t = time.perf_counter()
        self.volume.update(e.Pa, e.Pd, probes=None if plan is None else plan.probes)
        ms["probes"] = 1e3 * (time.perf_counter() - t)
        sun_on = e.sun_visible and sun.above_horizon
        lit = Lighting(
            Pa=e.Pa,
            Pd=e.Pd,
            l=l,
            coeffs=self.volume.coeffs,
            sun=sun_on if plan is None else plan.sun,
            real_shadows=True if plan is None else plan.real_shadows,
            virtual_shadows=True if plan is None else plan.virtual_shadows,
        )
        t = time.perf_counter()
        res = self.renderer.render(lit)
        hdr = composite(res.layer, frame.I)
        ms["render"] = 1e3 * (time.perf_counter() - t)
        return Augmented(
            hdr=hdr,
            layer=res,
            result=r,
            casters=self.renderer.caster_log,
            ms=ms,
            plan=plan,
            lighting=lit,
        )

    def _camera_bounce(self, l) -> np.ndarray:
        """The camera-space sun-bounce basis ``(H, W, 3)`` for sun ``l`` (Mitsuba,
        ``bounce_spp`` cosine rays per pixel off the albedo env map, edge-aware filtered), for
        the renderer's darkening; cached per sun direction (:attr:`bounce`)."""
        from ibl_dr import reference as R
        from ibl_dr.albedo import sun_emitter_dict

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

    def close(self) -> None:
        self.renderer.close()

    def __enter__(self) -> Augmenter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
