"""The effect planner: per frame, simulate only the effects the scene calls for, and say why.

For a frame's estimate and sun direction ``l`` it decides (:class:`Plan`, every decision with
its reason):

- ``sun`` — the direct sun term and its shadow passes: off when the estimate says the sun is
  hidden (``sun_visible = false``) or it is below the horizon;
- ``real_shadows`` (real casters on the virtual objects): only when some object point that
  faces the sun lies in a real caster's shadow — Mitsuba shadow rays toward ``l`` from the
  objects' vertices;
- ``virtual_shadows`` (objects on the real scene, and on themselves): only when an object's
  shadow falls on a real surface the camera sees — rays from the objects' vertices along
  ``−l`` onto the real model, the hits projected into the camera and tested against its depth
  (an object always shades itself where the sun grazes it; that is kept with the set);
- ``bounce`` — the sun-bounce term of the 3-term model: reported as the share of the sun's bounce
  in the light the estimate's candidate pixels receive (``b·Pd`` over ``c·Pa + b·Pd``), kept
  above ``bounce_threshold``;
- ``sun_maps`` — regenerate the per-sun maps (shadow maps, bounce basis): only when the sun
  moved past the caches' threshold (:class:`ibl_dr.offline.transport.SunMapCache` decides;
  reported);
- ``probes`` — the probes a lookup at the objects' vertices can read
  (:func:`ibl_dr.lighting.volume.probes_near`), the neighbourhood the update needs.

The two shadow tests depend on ``l`` alone and are cached while the sun moves less than
``threshold_deg``. Decisions are logged at INFO (``ibl_dr.augment.planner``).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from ibl_dr.lighting.volume import probes_near
from ibl_dr.mitsuba import wrappers as R
from ibl_dr.offline import transport as O
from ibl_dr.scene.spec import virtual_mesh

log = logging.getLogger(__name__)


@dataclass
class Plan:
    """The effects of one frame; ``why`` ``{effect: reason}``."""

    sun: bool
    real_shadows: bool
    virtual_shadows: bool
    bounce: bool
    bounce_share: float
    probes: np.ndarray
    why: dict = field(default_factory=dict)

    def to_json(self) -> dict:
        return {
            "sun": self.sun,
            "real_shadows": self.real_shadows,
            "virtual_shadows": self.virtual_shadows,
            "bounce": self.bounce,
            "bounce_share": self.bounce_share,
            "probes": len(self.probes),
            "why": dict(self.why),
        }


class EffectPlanner:
    """Plans the effects of the frames of ``scene`` (module docstring). ``layout``: the probe
    layout (for the neighbourhood); ``max_points``: object vertices sampled for the shadow
    tests; ``bounce_threshold``: the bounce share below which the 3-term model's bounce is not
    needed; ``mscene``, ``camera_gbuffer``: the real-scene Mitsuba scene and the camera
    G-buffer when the caller has them (made here otherwise)."""

    def __init__(
        self,
        scene,
        layout,
        *,
        max_points: int = 2000,
        bounce_threshold: float = 0.02,
        threshold_deg: float = 0.5,
        mscene=None,
        camera_gbuffer=None,
    ):

        self.scene, self.layout = scene, layout
        self.bounce_threshold = float(bounce_threshold)
        pts, nrm = [], []
        for v in scene.virtual_objects:
            m = virtual_mesh(v)
            pts.append(m.vertices)
            nrm.append(m.normals if m.normals is not None else np.zeros_like(m.vertices))
        p, n = np.concatenate(pts), np.concatenate(nrm)
        k = np.random.default_rng(0).choice(len(p), size=min(max_points, len(p)), replace=False)
        self.points, self.normals = p[k], n[k]
        self.mscene = mscene or O.real_scene(scene)
        g = camera_gbuffer or O.camera_gbuffer(scene, mscene=self.mscene)
        self.camera_depth = g.distance
        self.probes = probes_near(layout, p, margin=1)
        # the two shadow tests depend on l alone: (shaded, facing, pixels) per sun direction
        self.geometry = O.SunMapCache(
            lambda l: (*self._in_real_shadow(l), self._shadow_pixels_seen(l)),
            threshold_deg=threshold_deg,
        )

    def _in_real_shadow(self, l) -> tuple[int, int]:
        """``(shaded, facing)``: object points facing the sun, and how many of them a real
        caster shades (points facing away shade themselves; the real set cannot add to that)."""

        facing = self.normals @ l > 0
        if not facing.any():
            return 0, 0
        s = R.sun_visibility(self.mscene, self.points[facing], self.normals[facing], l)
        return int(np.count_nonzero(s < 0.5)), int(facing.sum())

    def _shadow_pixels_seen(self, l) -> int:
        """How many camera pixels see a real surface point that an object point shades."""

        hits = R.cast_rays(self.mscene, self.points, np.broadcast_to(-l, self.points.shape))
        q = hits.position[hits.valid]
        if len(q) == 0:
            return 0
        cam = self.scene.camera
        x = (q - cam.world_from_camera[:3, 3]) @ cam.world_from_camera[:3, :3]  # camera frame
        front = x[:, 2] < 0
        x = x[front]
        col = cam.cx + cam.fx * x[:, 0] / -x[:, 2]
        row = cam.cy - cam.fy * x[:, 1] / -x[:, 2]
        w, h = cam.resolution
        inside = (col >= 0) & (col < w) & (row >= 0) & (row < h)
        r, c = row[inside].astype(int), col[inside].astype(int)
        dist = np.linalg.norm(x[inside], axis=1)
        seen = dist <= self.camera_depth[r, c] * (1 + 1e-3) + 1e-3
        return int(np.unique(r[seen] * w + c[seen]).size)

    def plan(self, result, l, *, basis=None, sun_maps_recomputed: bool = False) -> Plan:
        """The plan for a frame: ``result`` its :class:`~ibl_dr.perframe.estimator.FrameResult`,
        ``l`` the sun direction; ``basis`` the estimate's
        :class:`~ibl_dr.perframe.samples.SampleBasis` (for the bounce share);
        ``sun_maps_recomputed`` whether the per-sun maps were rebuilt."""
        e = result.estimate
        l = np.asarray(l, np.float64) / np.linalg.norm(l)
        why = {}
        above = bool(result.sun.above_horizon)
        sun = above and bool(e.sun_visible)
        why["sun"] = (
            "sun visible"
            if sun
            else ("sun below the horizon" if not above else f"sun hidden ({e.reason})")
        )
        real = virt = False
        if sun:
            n_shade, n_facing, n_px = self.geometry.get(l)
            real = n_shade > 0
            why["real_shadows"] = (
                f"{n_shade} of {n_facing} sunward object points in a real caster's shadow"
                if real
                else f"none of {n_facing} sunward object points in a real caster's shadow"
            )
            virt = n_px > 0
            why["virtual_shadows"] = (
                f"the objects' shadow reaches {n_px} visible pixels"
                if virt
                else "the objects' shadow falls on nothing the camera sees"
            )
        else:
            why["real_shadows"] = why["virtual_shadows"] = "no sun term"
        share = 0.0
        if basis is not None and sun:
            Pa, Pd = np.asarray(e.Pa), np.asarray(e.Pd)
            bounce_light = float(np.mean(basis.b * Pd))
            total = float(np.mean(basis.c_shape * Pa)) + bounce_light
            share = bounce_light / total if total > 0 else 0.0
        bounce = share > self.bounce_threshold
        why["bounce"] = (
            f"sun bounce {share:.1%} of the light on the candidate pixels "
            f"({'>' if bounce else '≤'} {self.bounce_threshold:.0%})"
        )
        why["sun_maps"] = "sun moved: rebuilt" if sun_maps_recomputed else "sun within threshold"
        why["probes"] = f"{len(self.probes)} of {self.layout.n_probes} probes near the objects"
        plan = Plan(sun, real, virt, bounce, share, self.probes, why)
        for k, v in why.items():
            log.info("plan %s: %s", k, v)
        return plan
