"""Real-time rendering of virtual objects into a camera frame: :class:`RealtimeRenderer`.

Reference: T. Jensen, M. S. Andersen and C. B. Madsen, "Real-time image based lighting for
outdoor augmented reality under dynamically changing illumination conditions", GRAPP 2006.

Per frame, into one :class:`~ibl_dr.core.gl.FloatFramebuffer` (RGBA32F + D24S8): 1. depth of the
real scene model (phantom geometry) and of the virtual objects; 2. the objects' ambient
``ρ/π · E(x, n)`` from the irradiance volume's SH9 probes; 3.–4. the real and virtual casters'
stencil shadow volumes (depth-fail, Everitt & Kilgard 2002); 5. the sun ``ρ/π · Pd · max(n·l, 0)``
where the stencil is 0 (:mod:`ibl_dr.render.passes`); 6. the real surfaces' darkening ``k``
(:mod:`ibl_dr.render.darkening`). Casters that are not closed cast through a shadow map
(:mod:`ibl_dr.render.shadow_volume`); supersampling and soft shadows over the sun's disc are
options. The layer and its composite: :mod:`ibl_dr.render.composite`; radiance in the unit of
``Pa``/``Pd`` over sr (docs/CONVENTIONS.md). Design, measurements and history: docs/RENDER.md.
"""

from __future__ import annotations

import logging
import time

import numpy as np

from ibl_dr.core import gl as G
from ibl_dr.core.gl_draw import MeshBuffers
from ibl_dr.offline.transport import SunMapCache
from ibl_dr.render.composite import RenderResult, resolve_supersampled
from ibl_dr.render.darkening import DarkeningPasses
from ibl_dr.render.frame import (
    Lighting,
    box_corners,
    clip_from_camera,
    screen_window,
    shadow_hull,
    sun_disc_directions,
    window_union,
)
from ibl_dr.render.gpu_resources import (
    ProbeTextures,
    ShadowMap,
    VolumeBuffer,
    albedo_texture,
    image_texture,
)
from ibl_dr.render.passes import ScenePasses
from ibl_dr.render.shadow_volume import shadow_volume, sort_casters
from ibl_dr.scene.spec import surface_mesh, virtual_mesh

log = logging.getLogger(__name__)

LOOKUPS = ("vertex", "pixel")
#: How far (degrees) the sun moves before the self-occlusion's sun fill is recomputed: it is
#: smooth in ``l`` (an average over the occluders' normals), unlike the shadow volumes.
FILL_THRESHOLD_DEG = 0.5
#: Samples per side of a camera pixel (:class:`RealtimeRenderer` ``supersample``).
SUPERSAMPLES = (1, 2, 3, 4)
DARKENING = ("normal", "paper")


def _camera_image(a, height: int, width: int, name: str, *, gray: bool = False) -> np.ndarray:
    """``a`` as a float32 ``(H, W, 3)`` camera image (``gray``: ``(H, W)`` also taken, for all
    three channels); raises naming ``name`` on another shape."""
    a = np.asarray(a, np.float32)
    shapes = ((height, width), (height, width, 3)) if gray else ((height, width, 3),)
    if a.shape not in shapes:
        want = " or ".join(str(s) for s in shapes)
        raise ValueError(f"{name} must be {want}, got {a.shape}")
    return np.repeat(a[..., None], 3, axis=2) if a.ndim == 2 else a.copy()


def _nonzero_window(img: np.ndarray, ss: int):
    """The window ``(x, y, w, h)`` (framebuffer pixels at ``ss`` samples a side, GL rows
    bottom-up) of the nonzero pixels of the camera image ``img`` ``(H, W, 3)``; None if none."""
    ys, xs = np.nonzero(np.any(img != 0, axis=-1))
    if not len(ys):
        return None
    h = img.shape[0]
    box = (int(xs.min()), h - 1 - int(ys.max()), int(np.ptp(xs)) + 1, int(np.ptp(ys)) + 1)
    return tuple(ss * v for v in box)


class RealtimeRenderer(ScenePasses, DarkeningPasses):
    """Renders the virtual objects of ``scene`` with the lighting of a frame (module docstring).

    ``layout``: the :class:`ibl_dr.lighting.volume.ProbeLayout` whose coefficients
    :meth:`render` receives. ``lookup``: ``"vertex"`` (the paper) or ``"pixel"``.
    ``specular``: ``(ks, shininess)`` of an optional normalised Blinn-Phong lobe for the sun
    on every virtual object (``f = ρ/π + ks·(n + 8)/(8π)·(n·h)ⁿ``), None for diffuse only.
    ``sky_occlusion``: ``(H, W)`` or ``(H, W, 3)`` the share ``a`` of the ambient the objects
    take from the real surfaces, ``E_amb → (1 − a)·E_amb`` (:func:`ibl_dr.lighting.occlusion.
    object_sky_occlusion`, or :class:`~ibl_dr.lighting.occlusion.LightExchange` updated per frame by
    :meth:`set_sky_occlusion`; normal-aware darkening only; its nonzero pixels are the window
    the occlusion passes draw in), None for the paper's sun shadows alone.
    ``self_visibility``: per virtual object ``(n_vertices, 3)`` factors on its ambient — the
    objects' own occlusion of their ambient light, which the probes (gathered against the real
    scene) do not see (:func:`ibl_dr.lighting.occlusion.object_self_visibility`,
    :func:`~ibl_dr.lighting.occlusion.multi_bounce`); None: 1 (the paper).
    ``self_sun_fill``: ``l ↦`` per object ``(n_vertices, 3)``, the irradiance per unit ``Pd``
    the sun brings each vertex by way of nearby surfaces and the probes miss, ``Pd·fill``
    added to the ambient (the objects' own sunlit parts, less the real surfaces the objects
    shade)
    (:meth:`ibl_dr.lighting.occlusion.SelfOcclusion.sun_fill`; called when the sun has moved more
    than :data:`FILL_THRESHOLD_DEG`, through :attr:`fill_cache`, which can compute it ahead), or
    None.
    ``supersample``: samples per side of a pixel (docs/RENDER.md). ``sun_samples``: sun
    directions spread over the sun's disc (:data:`~ibl_dr.core.conventions.SUN_RADIUS_DEG`)
    for the virtual objects' shadows on the real scene, each with its own shadow volumes, the
    darkening averaged over them (penumbrae; 1: the hard shadow of the sun's centre, the
    paper's).
    ``darkening``: ``"normal"`` (needs ``sky_weight``, the camera G-buffer's ``c``
    ``(H, W, 3)``; without it ``c = 1``) or ``"paper"``. ``shadow_map_size``: texels per side of
    the fallback shadow maps. Needs an OpenGL context (:class:`~ibl_dr.core.gl.GLContext`;
    one is made and owned when ``context`` is None). ``frame_window``: draw every pass only in
    :attr:`window`, the framebuffer window a frame can change (the objects, their shadows over
    the sun's disc within the scene's box, the occlusion's window; the layer is ``(1, 1, 1, 0)``
    elsewhere, bit for bit what the whole frame gives), False for the whole frame."""

    def __init__(
        self,
        scene,
        layout,
        *,
        lookup: str = "vertex",
        darkening: str = "normal",
        sky_weight: np.ndarray | None = None,
        context: G.GLContext | None = None,
        shadow_map_size: int = 2048,
        near: float = 0.05,
        specular: tuple[float, float] | None = None,
        sky_occlusion: np.ndarray | None = None,
        supersample: int = 1,
        self_visibility: list | None = None,
        self_sun_fill=None,
        sun_samples: int = 1,
        frame_window: bool = True,
    ):
        self._set_options(sun_samples, supersample, lookup, darkening, specular)
        self.scene, self.layout = scene, layout
        scene.require("camera", "the real-time renderer")
        self.width, self.height = scene.camera.resolution
        if self.width < 1 or self.height < 1:
            raise ValueError(f"RealtimeRenderer: camera resolution {scene.camera.resolution}")
        # real surfaces (phantom), virtual objects and the per-pixel inputs: checked before any
        # GL object is made
        self.real = [(s.name, surface_mesh(s)) for s in scene.surfaces]
        self.virtual = [(v, virtual_mesh(v)) for v in scene.virtual_objects]
        self._vis = self._checked_self_visibility(self_visibility)
        c, ao = self._checked_images(sky_weight, sky_occlusion)
        self._own_ctx = context is None
        self.ctx = context or G.GLContext()
        self.ctx.make_current()
        cam = scene.camera
        self.clip_from_world = clip_from_camera(cam, near=near) @ np.linalg.inv(
            cam.world_from_camera
        )
        self.fbo = G.FloatFramebuffer(self.ss * self.width, self.ss * self.height)
        self._make_programs()
        self.quad_vao = int(G.GL.glGenVertexArrays(1))
        self._make_meshes(self_sun_fill)
        self._check_region()
        self._make_casters(shadow_map_size)
        self.probes = ProbeTextures(layout)
        self._make_image_textures(c, ao)
        self.near, self.frame_window = float(near), bool(frame_window)
        self._objects_window = self._hull_window(
            np.concatenate([box_corners(m.vertices) for _, m in self.virtual])
            if self.virtual else np.zeros((0, 3))
        )  # fmt: skip
        self.window = self._frame_window_for(None)
        self._l = None
        self._soft_stale = True  # the sun samples' shares: rebuilt at the next soft darkening
        self._soft_box = None
        self._sets_on = {"real": True, "virtual": True}
        self._dummy_sm = image_texture(np.ones((1, 1, 1), np.float32))

    # -- setup steps
    def _set_options(self, sun_samples, supersample, lookup, darkening, specular) -> None:
        """Check and keep the rendering options (class docstring)."""
        if int(sun_samples) < 1:
            raise ValueError(f"RealtimeRenderer: sun_samples must be ≥ 1, got {sun_samples!r}")
        self.sun_samples = int(sun_samples)
        if supersample not in SUPERSAMPLES:
            raise ValueError(
                f"RealtimeRenderer: supersample must be one of {SUPERSAMPLES}, got {supersample!r}"
            )
        self.ss = int(supersample)
        if lookup not in LOOKUPS:
            raise ValueError(f"RealtimeRenderer: lookup must be one of {LOOKUPS}, got {lookup!r}")
        if darkening not in DARKENING:
            raise ValueError(
                f"RealtimeRenderer: darkening must be one of {DARKENING}, got {darkening!r}"
            )
        ks, shininess = (0.0, 1.0) if specular is None else map(float, specular)
        if not (0 <= ks <= 1 and shininess >= 0):
            raise ValueError(
                f"RealtimeRenderer: specular must be (ks in [0, 1], shininess ≥ 0), got {specular}"
            )
        self.ks, self.shininess = ks, shininess
        self.lookup, self.darkening = lookup, darkening

    def _checked_self_visibility(self, self_visibility) -> list[np.ndarray]:
        """Per object ``(n_vertices, 3)`` float32 ambient factors (1 when None)."""
        n_v = [len(m.vertices) for _, m in self.virtual]
        if self_visibility is None:
            self_visibility = [np.ones((n, 3)) for n in n_v]
        if len(self_visibility) != len(n_v) or any(
            np.shape(a) != (n, 3) for a, n in zip(self_visibility, n_v, strict=False)
        ):
            raise ValueError(
                "RealtimeRenderer: self_visibility must be one (n_vertices, 3) array per "
                f"virtual object ({n_v} vertices)"
            )
        return [np.asarray(v, np.float32) for v in self_visibility]

    def _checked_images(self, sky_weight, sky_occlusion) -> tuple[np.ndarray, np.ndarray]:
        """The camera G-buffer's sky weight ``c`` (1 when None) and the objects' sky occlusion
        ``a`` (0 when None), ``(H, W, 3)`` float32 each; sets :attr:`occlusion` (the occlusion
        passes run: normal-aware darkening and some ``a ≠ 0``) and :attr:`ao_box` (their
        window)."""
        h, w = self.height, self.width
        c = np.ones((h, w, 3), np.float32)
        if sky_weight is not None:
            c = _camera_image(sky_weight, h, w, "sky_weight")
        ao = np.zeros((h, w, 3), np.float32)
        if sky_occlusion is not None:
            ao = _camera_image(sky_occlusion, h, w, "sky_occlusion", gray=True)
        # the occlusion passes touch only this window (GL rows bottom-up, framebuffer pixels)
        self.ao_box = _nonzero_window(ao, self.ss)
        self.occlusion = (
            sky_occlusion is not None and self.darkening == "normal" and self.ao_box is not None
        )
        self.sky_occlusion = ao
        return c, ao

    def _make_meshes(self, self_sun_fill) -> None:
        """The real and virtual meshes' GL buffers; the objects' per-vertex ambient factors, sun
        fill and ambient offset (vertex attributes 2–4)."""
        self.real_buf = [MeshBuffers.from_mesh(m) for _, m in self.real]
        self.self_sun_fill = self_sun_fill
        self.fill_cache = (
            None if self_sun_fill is None
            else SunMapCache(self_sun_fill, threshold_deg=FILL_THRESHOLD_DEG)
        )  # fmt: skip
        self._fill_shown = None  # the fills uploaded last
        self.fill = [np.zeros((len(v), 3), np.float32) for v in self._vis]
        self.ambient_offset = [np.zeros((len(v), 3), np.float32) for v in self._vis]
        self.virtual_buf = [
            MeshBuffers.from_mesh(m, self._vertex_extra(k)) for k, (_, m) in enumerate(self.virtual)
        ]
        self.base_tex = [
            albedo_texture(v.material.texture)
            if v.material is not None and v.material.texture is not None
            else None
            for v, _ in self.virtual
        ]

    def _make_casters(self, shadow_map_size: int) -> None:
        """Sort the casters (shadow volume or map, :func:`~ibl_dr.render.shadow_volume.
        sort_casters`, logged) and make their volume buffers and shadow maps."""
        lay = self.layout
        corners = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], np.float64)
        lo = lay.origin
        hi = lay.origin + (np.asarray(lay.shape) - 1) * lay.spacing
        region_pts = lo + corners * (hi - lo)
        eye = np.asarray(self.scene.camera.world_from_camera)[:3, 3]
        sets = {
            "real": [(n, m, b) for (n, m), b in zip(self.real, self.real_buf, strict=True)],
            "virtual": [
                (v.name, m, b) for (v, m), b in zip(self.virtual, self.virtual_buf, strict=True)
            ],
        }
        sorted_ = sort_casters(sets, eye, region_pts)
        self.casters = sorted_.volumes
        self.caster_log = sorted_.log
        for line in self.caster_log:
            log.info("caster %s", line)
        self.volumes = {"real": VolumeBuffer(), "virtual": VolumeBuffer()}
        # per sun sample: (the real set's volumes, the virtual set's)
        self.soft_volumes = [
            (VolumeBuffer(), VolumeBuffer())
            for _ in range(self.sun_samples if self.sun_samples > 1 else 0)
        ]
        self.shadow_maps = {
            k: ShadowMap(v, shadow_map_size) if v else None for k, v in sorted_.mapped.items()
        }

    def _make_image_textures(self, c: np.ndarray, ao: np.ndarray) -> None:
        """The camera-space textures: ``a``, ``c``, the sun bounce ``b`` (0 until
        :meth:`set_bounce`) and, with sun samples, their shares at the framebuffer's size."""
        self.ao_tex = image_texture(ao)
        self.c_tex = image_texture(c)
        self.b_tex = image_texture(np.zeros((self.height, self.width, 3), np.float32))
        self.f_tex = image_texture(np.zeros((1, 1, 1), np.float32))
        if self.soft_volumes:  # the sun samples' f_r and f_v, at the framebuffer's size
            G.GL.glBindTexture(G.GL.GL_TEXTURE_2D, self.f_tex)
            G.GL.glTexImage2D(
                G.GL.GL_TEXTURE_2D, 0, G.GL.GL_RGBA32F, self.fbo.width, self.fbo.height, 0,
                G.GL.GL_RGBA, G.GL.GL_FLOAT, None,
            )  # fmt: skip
            G.GL.glBindTexture(G.GL.GL_TEXTURE_2D, 0)

    # -- vertex attributes, the probe region and the sun's volumes
    def _vertex_extra(self, k: int) -> np.ndarray:
        """Object ``k``'s vertex attributes at locations 2–5: ``[F, u, fill, v, offset, 0,
        ρ_v, 0]`` ``(V, 16)``: ``(u, v)`` its material's texture coordinates (0 without),
        ``ρ_v`` its vertex colours (1 without)."""
        vis = self._vis[k]
        n = len(vis)
        mat = self.virtual[k][0].material
        uv = mat.uv if mat is not None and mat.uv is not None else np.zeros((n, 2))
        rho = mat.vertex_color if mat is not None and mat.vertex_color is not None else None
        rho = np.ones((n, 3)) if rho is None else rho
        z = np.zeros((n, 1))
        cols = (vis, uv[:, :1], self.fill[k], uv[:, 1:], self.ambient_offset[k], z, rho, z)
        return np.concatenate([np.asarray(c, np.float32) for c in cols], axis=1)

    def set_ambient_offset(self, offsets: list[np.ndarray]) -> None:
        """Per object ``(n_vertices, 3)`` irradiance added to its ambient (the frame's: e.g. the
        light the real surfaces around it lose to the objects, :class:`ibl_dr.lighting.occlusion.
        LightExchange`); uploaded now."""
        self.ctx.make_current()
        for k, (o, (_, m)) in enumerate(zip(offsets, self.virtual, strict=True)):
            o = np.asarray(o, np.float32)
            if o.shape != (len(m.vertices), 3):
                raise ValueError(
                    f"ambient offset of object {k}: expected {(len(m.vertices), 3)}, got {o.shape}"
                )
            self.ambient_offset[k] = o
            self.virtual_buf[k].update_extra(self._vertex_extra(k))

    def sun_fill(self, l: np.ndarray) -> list[np.ndarray]:
        """Per object the sun fill ``(n_vertices, 3)`` for sun ``l`` (``self_sun_fill``),
        recomputed and uploaded only when the sun has moved more than
        :data:`FILL_THRESHOLD_DEG` since it last was (it is smooth in ``l``; shadow rays)."""
        if self.fill_cache is None:
            return self.fill
        fills = self.fill_cache.get(np.asarray(l, np.float64))
        if fills is not self._fill_shown:
            self.fill = [np.asarray(f, np.float32).reshape(-1, 3) for f in fills]
            self.ctx.make_current()
            for k, buf in enumerate(self.virtual_buf):
                buf.update_extra(self._vertex_extra(k))
            self._fill_shown = fills
        return self.fill

    def _check_region(self) -> None:
        lo = self.layout.origin
        hi = lo + (np.asarray(self.layout.shape) - 1) * self.layout.spacing
        for v, m in self.virtual:
            p = np.asarray(m.vertices)
            tol = 0.5 * np.broadcast_to(self.layout.spacing, (3,))
            out = np.any((p < lo - tol) | (p > hi + tol), axis=1)
            if out.any():
                log.warning(
                    "virtual object %r: %d of %d vertices more than half a probe spacing "
                    "outside the probe region %s–%s m; their ambient is the region's boundary "
                    "value (clamped lookup)",
                    v.name, int(out.sum()), len(p), np.round(lo, 3).tolist(),
                    np.round(hi, 3).tolist(),
                )  # fmt: skip

    def _sun_moved(self, l: np.ndarray) -> None:
        """Rebuild the shadow volumes and shadow maps (and the self-occlusion's sun fill) for a
        new sun direction."""
        self.sun_fill(l)
        for kind in ("real", "virtual"):
            self.volumes[kind].upload(self._volume_vertices(kind, l))
            sm = self.shadow_maps[kind]
            if sm is not None:
                self.p_depth.use()
                sm.render(self.p_depth, l)
        dirs = sun_disc_directions(l, self.sun_samples)
        for bufs, d in zip(self.soft_volumes, dirs, strict=False):
            for buf, kind in zip(bufs, ("real", "virtual"), strict=True):
                buf.upload(self._volume_vertices(kind, d))
        self._l = l.copy()
        self._soft_stale = True
        self.window = self._frame_window_for(l)

    def _hull_window(self, points: np.ndarray):
        """The framebuffer window of the convex hull of ``points`` ``(N, 3)`` (world), or None."""
        if not len(points):
            return None
        size = (self.fbo.width, self.fbo.height)
        return screen_window(points, self.clip_from_world, size, 0.5 * self.near)

    def _frame_window_for(self, l: np.ndarray | None):
        """:attr:`window` for sun ``l`` (None: no sun yet): the objects', the occlusion's and the
        objects' shadows' over the sun's disc (:func:`~ibl_dr.render.frame.shadow_hull` in the
        box of the whole scene); None (the whole frame) when ``frame_window`` is off."""
        if not self.frame_window:
            return None
        boxes = [self._objects_window, self.ao_box if self.occlusion else None]
        if l is not None and self.virtual:
            pts = [box_corners(m.vertices) for _, m in self.virtual]
            every = np.concatenate(pts + [np.asarray(m.vertices) for _, m in self.real])
            lo, hi = every.min(axis=0), every.max(axis=0)
            for d in sun_disc_directions(l, self.sun_samples):
                hull = np.concatenate([shadow_hull(c, d, lo, hi) for c in pts])
                boxes.append(self._hull_window(hull))
        return window_union(*boxes)

    def _frame_scissor(self, box=None) -> None:
        """Scissor the passes to ``box`` (framebuffer pixels) within :attr:`window`, or to the
        window alone; no scissor when both are None (the whole frame)."""
        GL = G.GL
        win = self.window
        if box is not None and win is not None:
            x0, y0 = max(box[0], win[0]), max(box[1], win[1])
            x1 = min(box[0] + box[2], win[0] + win[2])
            y1 = min(box[1] + box[3], win[1] + win[3])
            win = (x0, y0, max(x1 - x0, 0), max(y1 - y0, 0))
        elif box is not None:
            win = box
        if win is None:
            GL.glDisable(GL.GL_SCISSOR_TEST)
        else:
            GL.glEnable(GL.GL_SCISSOR_TEST)
            GL.glScissor(*win)

    def _volume_vertices(self, kind: str, l: np.ndarray) -> np.ndarray:
        """The shadow volumes ``(N, 4)`` of the caster set ``kind`` for sun ``l``."""
        parts = [shadow_volume(c, l) for c in self.casters[kind]]
        parts = [p for p in parts if len(p)]
        return np.concatenate(parts) if parts else np.zeros((0, 4), np.float32)

    # -- a frame
    def render(self, lighting: Lighting, *, keep_stencil: bool = False) -> RenderResult:
        """Render the virtual objects and their shadows for ``lighting``; returns the layer to
        composite (:func:`~ibl_dr.render.composite.composite`), with ``keep_stencil`` its
        stencil too (counted within :attr:`window` alone: 0 outside it)."""
        GL = G.GL
        t0 = time.perf_counter()
        self.ctx.make_current()
        Pa, Pd, l, sun = self._frame_lighting(lighting)
        ms = {}
        self.probes.upload(np.asarray(lighting.coeffs))
        if sun and (self._l is None or float(l @ self._l) < 1 - 1e-12):
            self._sun_moved(l)
        ms["setup"] = 1e3 * (time.perf_counter() - t0)
        self._depth_pass()
        self._ambient_pass(Pd, l, sun)
        if sun:
            self._shadow_volume_passes()
            self._sun_pass()
            # 6. darkening of real surfaces: in a virtual volume and not real-shadowed; the
            # objects' sky occlusion everywhere; with sun samples, averaged over their volumes
            if not self.soft_volumes or not self._sets_on["virtual"]:
                self._darken(Pa, Pd, l, sun=True)
            else:
                self._darken_soft(Pa, Pd, l)
            GL.glDisable(GL.GL_STENCIL_TEST)
        elif self.occlusion:
            self._darken(Pa, Pd, l, sun=False)
        GL.glDepthMask(GL.GL_TRUE)
        GL.glDisable(GL.GL_SCISSOR_TEST)
        GL.glFinish()
        ms["draw"] = 1e3 * (time.perf_counter() - t0) - ms["setup"]
        return self._read_back(ms, keep_stencil)

    def _frame_lighting(self, lighting: Lighting):
        """``(Pa, Pd, l, sun)`` of ``lighting`` (``l`` normalised; ``sun``: the direct term
        runs — visible, above the horizon, ``Pd > 0``); sets the shadow sets it switches on."""
        Pa = np.asarray(lighting.Pa, np.float64).reshape(3)
        Pd = np.asarray(lighting.Pd, np.float64).reshape(3)
        l = np.asarray(lighting.l, np.float64).reshape(3)
        l = l / np.linalg.norm(l)
        sun = bool(lighting.sun) and l[1] > 0 and float(Pd.max()) > 0
        self._sets_on = {
            "real": bool(lighting.real_shadows),
            "virtual": bool(lighting.virtual_shadows),
        }
        return Pa, Pd, l, sun

    def _read_back(self, ms: dict, keep_stencil: bool) -> RenderResult:
        """The framebuffer read back (and resolved to camera pixels when supersampled)."""
        t1 = time.perf_counter()
        layer = self.fbo.read_rgba()  # (1, 1, 1, 0) outside the window: the clear
        stencil = self.fbo.read_stencil() if keep_stencil else None
        ms["readback"] = 1e3 * (time.perf_counter() - t1)
        if self.ss == 1:
            return RenderResult(layer=layer, stencil=stencil, ms=ms)
        t1 = time.perf_counter()
        res = resolve_supersampled(layer, self.ss)
        res.stencil = None if stencil is None else stencil[:: self.ss, :: self.ss].copy()
        ms["resolve"] = 1e3 * (time.perf_counter() - t1)
        res.ms = ms
        return res

    def set_bounce(self, b: np.ndarray | None) -> None:
        """The camera-space sun-bounce basis ``b`` ``(H, W, 3)`` (irradiance per unit ``Pd``)
        of the current sun for the normal-aware darkening — what a blocked sun still leaves is
        ``c·Pa + b·Pd`` (3-term model) — or None for ``c·Pa`` alone."""
        h, w = self.height, self.width
        b = np.zeros((h, w, 3), np.float32) if b is None else np.asarray(b, np.float32)
        if b.shape != (h, w, 3):
            raise ValueError(f"bounce must be ({h}, {w}, 3), got {b.shape}")
        self.ctx.make_current()
        G.GL.glBindTexture(G.GL.GL_TEXTURE_2D, self.b_tex)
        G.GL.glTexSubImage2D(
            G.GL.GL_TEXTURE_2D, 0, 0, 0, w, h, G.GL.GL_RGB, G.GL.GL_FLOAT,
            np.ascontiguousarray(b[::-1]),
        )  # fmt: skip
        G.GL.glBindTexture(G.GL.GL_TEXTURE_2D, 0)

    def set_sky_occlusion(self, a: np.ndarray, pixels: np.ndarray) -> None:
        """New occlusion factors ``a`` ``(N, 3)`` at the flat camera pixels ``pixels`` ``(N,)``
        (``row·W + col``), inside the window the renderer was made with (the others keep
        theirs); uploads the window alone."""
        if self.ao_box is None:
            raise ValueError("set_sky_occlusion: the renderer was made without sky_occlusion")
        a = np.asarray(a, np.float32)
        if a.shape != (len(pixels), 3):
            raise ValueError(f"sky occlusion must be ({len(pixels)}, 3), got {a.shape}")
        flat = self.sky_occlusion.reshape(-1, 3)
        flat[pixels] = a
        x, y, w, h = (v // self.ss for v in self.ao_box)  # camera pixels, GL rows bottom-up
        top = self.height - y - h
        win = self.sky_occlusion[top : top + h, x : x + w][::-1]
        self.ctx.make_current()
        G.GL.glBindTexture(G.GL.GL_TEXTURE_2D, self.ao_tex)
        G.GL.glPixelStorei(G.GL.GL_UNPACK_ALIGNMENT, 1)
        G.GL.glTexSubImage2D(
            G.GL.GL_TEXTURE_2D, 0, x, y, w, h, G.GL.GL_RGB, G.GL.GL_FLOAT,
            np.ascontiguousarray(win),
        )  # fmt: skip
        G.GL.glBindTexture(G.GL.GL_TEXTURE_2D, 0)

    def close(self) -> None:
        """Free the GL objects (and the context, when this renderer made it)."""
        if self.ctx.closed:
            return
        self.ctx.make_current()
        for b in self.real_buf + self.virtual_buf:
            b.delete()
        for v in [*self.volumes.values(), *(b for pair in self.soft_volumes for b in pair)]:
            v.delete()
        for sm in self.shadow_maps.values():
            if sm is not None:
                sm.delete()
        self.probes.delete()
        for p in self._programs():
            p.delete()
        G.GL.glDeleteTextures(5, [self.c_tex, self._dummy_sm, self.ao_tex, self.b_tex, self.f_tex])
        own = [t for t in self.base_tex if t is not None]
        if own:
            G.GL.glDeleteTextures(len(own), own)
        G.GL.glDeleteVertexArrays(1, [self.quad_vao])
        self.fbo.delete()
        if self._own_ctx:
            self.ctx.close()

    def __enter__(self) -> RealtimeRenderer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
