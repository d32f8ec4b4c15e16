"""The renderer's shading passes on the virtual objects, steps 1–5 of a frame (Jensen, Andersen
& Madsen 2006): depth of the phantom real scene and the objects, the objects' ambient from the
probes, the two sets of stencil shadow volumes (depth-fail, Everitt & Kilgard 2002: real set →
:data:`~ibl_dr.render.composite.REAL_FLAG`, virtual set counted in
:data:`~ibl_dr.render.composite.VIRTUAL_BITS`) and the sun where the stencil is 0.

Radiance ``ρ/π · E`` (ambient, ``α = 1``) plus ``f · Pd · max(n·l, 0) · s`` (sun, additive)
with ``f = ρ/π`` and an optional normalised Blinn-Phong lobe; irradiance in the frame's unit.
:class:`ScenePasses` is a mixin of :class:`~ibl_dr.render.realtime.RealtimeRenderer` and reads
its GL state (programs, buffers, ``clip_from_world``, ``_sets_on``, ``shadow_maps``).
"""

from __future__ import annotations

import numpy as np

from ibl_dr.core import gl as G
from ibl_dr.core.gl_draw import ShaderProgram
from ibl_dr.core.glsl import shader_source
from ibl_dr.render.composite import REAL_FLAG, VIRTUAL_BITS

#: The texture unit of an object's base colour (probes use 0–6, the shadow maps 7–8).
BASE_TEX_UNIT = 9


class ScenePasses:
    """Passes 1–5 and the stencil and shadow-map helpers the darkening shares."""

    def _make_programs(self) -> None:
        """Compile the renderer's GLSL programs (``ibl_dr/render/shaders``, read by
        :func:`ibl_dr.core.glsl.shader_source`)."""

        def src(name: str) -> str:
            return shader_source(name, "ibl_dr.render")

        null = src("depth.frag.glsl")  # no colour output: depth and stencil only
        world = shader_source("world.vert.glsl", "ibl_dr.core")
        self.p_depth = ShaderProgram(src("depth.vert.glsl"), null, name="depth")
        self.p_object = ShaderProgram(
            src("object.vert.glsl"), src("object.frag.glsl"), name="object"
        )
        self.p_volume = ShaderProgram(src("volume.vert.glsl"), null, name="shadow volume")
        self.p_quad = ShaderProgram(src("quad.vert.glsl"), null, name="stencil quad")
        self.p_darken = ShaderProgram(world, src("darken.frag.glsl"), name="darkening")
        self.p_weight = ShaderProgram(world, src("weight.frag.glsl"), name="sun-sample weight")
        self.p_weight_sm = ShaderProgram(
            world, src("weight_sm.frag.glsl"), name="sun-sample weight (maps)"
        )

    def _programs(self) -> tuple[ShaderProgram, ...]:
        return (self.p_depth, self.p_object, self.p_volume, self.p_quad, self.p_darken,
                self.p_weight, self.p_weight_sm)  # fmt: skip

    # -- helpers
    def _bind_shadow_maps(self, prog: ShaderProgram, unit: int, *, real: bool = True) -> None:
        """Bind both shadow maps (the virtual set's when that set is on, the real set's when
        ``real``) to texture units ``unit``, ``unit + 1``."""
        on = []
        mats = []
        for k, kind in enumerate(("virtual", "real")):
            on_ = self._sets_on["virtual"] if kind == "virtual" else real
            sm = self.shadow_maps[kind] if on_ else None
            G.GL.glActiveTexture(G.GL.GL_TEXTURE0 + unit + k)
            G.GL.glBindTexture(G.GL.GL_TEXTURE_2D, sm.tex if sm else self._dummy_sm)
            on.append(1 if sm else 0)
            mats.append(sm.sm_from_world if sm else np.eye(4))
        G.GL.glActiveTexture(G.GL.GL_TEXTURE0)
        prog.set_uniform("sm_tex", np.array([unit, unit + 1]))
        prog.set_uniform("sm_on", np.array(on))
        prog.set_uniform("sm_from_world", np.stack(mats))
        texel = max((sm.texel_m for sm in self.shadow_maps.values() if sm), default=0.0)
        prog.set_uniform("sm_bias", 1e-4)
        prog.set_uniform("sm_normal_offset", 1.5 * texel)

    def _draw_volumes(self, kind, write_mask: int) -> None:
        """Count the volumes ``kind`` (``"real"``, ``"virtual"`` or a volume buffer) into the
        stencil bits ``write_mask`` (z-fail: back faces +1, front faces −1)."""
        GL = G.GL
        self.p_volume.use()
        self.p_volume.set_uniform("clip_from_world", self.clip_from_world)
        GL.glStencilMask(write_mask)
        GL.glStencilFunc(GL.GL_ALWAYS, 0, 0xFF)
        GL.glStencilOpSeparate(GL.GL_BACK, GL.GL_KEEP, GL.GL_INCR_WRAP, GL.GL_KEEP)
        GL.glStencilOpSeparate(GL.GL_FRONT, GL.GL_KEEP, GL.GL_DECR_WRAP, GL.GL_KEEP)
        (self.volumes[kind] if isinstance(kind, str) else kind).draw()

    def _clear_stencil_for_volumes(self) -> None:
        """Stencil cleared to 0, colour writes off, depth clamped (a sun sample's volumes)."""
        GL = G.GL
        GL.glColorMask(GL.GL_FALSE, GL.GL_FALSE, GL.GL_FALSE, GL.GL_FALSE)
        GL.glStencilMask(0xFF)
        GL.glClearStencil(0)
        GL.glClear(GL.GL_STENCIL_BUFFER_BIT)
        GL.glDepthFunc(GL.GL_LESS)
        GL.glEnable(GL.GL_DEPTH_CLAMP)

    def _quad(self) -> None:
        self.p_quad.use()
        G.GL.glBindVertexArray(self.quad_vao)
        G.GL.glDrawArrays(G.GL.GL_TRIANGLES, 0, 3)
        G.GL.glBindVertexArray(0)

    def _stencil_quad(self, func, ref: int, mask: int, write: int) -> None:
        """A full-screen pass on the stencil alone: where ``(ref & mask) func (stencil & mask)``
        the stencil bits in ``write`` become those of ``ref``."""
        GL = G.GL
        GL.glColorMask(GL.GL_FALSE, GL.GL_FALSE, GL.GL_FALSE, GL.GL_FALSE)
        GL.glDisable(GL.GL_DEPTH_TEST)
        GL.glStencilFunc(func, ref, mask)
        GL.glStencilOp(GL.GL_KEEP, GL.GL_KEEP, GL.GL_REPLACE)
        GL.glStencilMask(write)
        self._quad()
        GL.glEnable(GL.GL_DEPTH_TEST)
        GL.glStencilOp(GL.GL_KEEP, GL.GL_KEEP, GL.GL_KEEP)

    def _draw_objects(self, prog: ShaderProgram) -> None:
        """Draw every virtual object with its albedo: ``ρ`` (the scene's), or its material's
        ``factor · texture · vertex colour`` (texture on unit :data:`BASE_TEX_UNIT`)."""
        for (v, _), b, tex in zip(self.virtual, self.virtual_buf, self.base_tex, strict=True):
            m = v.material
            prog.set_uniform("albedo", np.asarray(m.factor if m else v.albedo, np.float64))
            prog.set_uniform("textured", 0 if tex is None else 1)
            # always on its own unit: two sampler types on one unit is a GL error at draw
            prog.set_uniform("base_tex", BASE_TEX_UNIT)
            if tex is not None:
                G.GL.glActiveTexture(G.GL.GL_TEXTURE0 + BASE_TEX_UNIT)
                G.GL.glBindTexture(G.GL.GL_TEXTURE_2D, tex)
                G.GL.glActiveTexture(G.GL.GL_TEXTURE0)
            b.draw()

    # -- passes
    def _depth_pass(self) -> None:
        """1. The frame cleared, then the depth of the phantom real scene and the objects."""
        GL = G.GL
        self.fbo.clear(color=(1.0, 1.0, 1.0, 0.0))
        self._frame_scissor()
        GL.glEnable(GL.GL_DEPTH_TEST)
        GL.glDisable(GL.GL_CULL_FACE)
        GL.glDisable(GL.GL_BLEND)
        GL.glDisable(GL.GL_STENCIL_TEST)
        GL.glColorMask(GL.GL_FALSE, GL.GL_FALSE, GL.GL_FALSE, GL.GL_FALSE)
        GL.glDepthMask(GL.GL_TRUE)
        GL.glDepthFunc(GL.GL_LESS)
        self.p_depth.use()
        self.p_depth.set_uniform("clip_from_world", self.clip_from_world)
        for b in self.real_buf + self.virtual_buf:
            b.draw()

    def _ambient_pass(self, Pd: np.ndarray, l: np.ndarray, sun: bool) -> None:
        """2. The objects' ambient ``ρ/π · E(x, n)`` from the probes (per vertex or pixel)."""
        GL = G.GL
        GL.glColorMask(GL.GL_TRUE, GL.GL_TRUE, GL.GL_TRUE, GL.GL_TRUE)
        GL.glDepthMask(GL.GL_FALSE)
        GL.glDepthFunc(GL.GL_LEQUAL)
        po = self.p_object
        po.use()
        po.set_uniform("clip_from_world", self.clip_from_world)
        po.set_uniform("per_vertex", 1 if self.lookup == "vertex" else 0)
        self.probes.bind(po, 0)
        self._bind_shadow_maps(po, 7, real=self._sets_on["real"])
        po.set_uniform("Pd", Pd)
        po.set_uniform("light_dir", l)
        po.set_uniform("pass_kind", 0)
        po.set_uniform("sun_fill_on", 1 if sun and self.self_sun_fill is not None else 0)
        self._draw_objects(po)

    def _shadow_volume_passes(self) -> None:
        """3–4. Shadow volumes: real set → flag bit 7; virtual set → count in bits 0–6."""
        GL = G.GL
        GL.glColorMask(GL.GL_FALSE, GL.GL_FALSE, GL.GL_FALSE, GL.GL_FALSE)
        GL.glEnable(GL.GL_STENCIL_TEST)
        GL.glDepthFunc(GL.GL_LESS)
        GL.glEnable(GL.GL_DEPTH_CLAMP)
        # the real set also masks the virtual shadows and the occlusion (already shaded)
        if self._sets_on["real"] or self._sets_on["virtual"] or self.occlusion:
            self._draw_volumes("real", 0xFF)
            # in a real volume (count ≠ 0 in bits 0–6) → exactly the flag
            self._stencil_quad(GL.GL_LESS, REAL_FLAG, VIRTUAL_BITS, 0xFF)
        if self._sets_on["virtual"]:
            self._draw_volumes("virtual", VIRTUAL_BITS)  # mod-128 count; bit 7 kept
        GL.glDisable(GL.GL_DEPTH_CLAMP)

    def _sun_pass(self) -> None:
        """5. The sun on the objects outside every volume, added to their ambient."""
        GL = G.GL
        GL.glColorMask(GL.GL_TRUE, GL.GL_TRUE, GL.GL_TRUE, GL.GL_TRUE)
        GL.glStencilMask(0x00)
        # real_shadows off: the real flag (bit 7) does not shade the objects
        GL.glStencilFunc(GL.GL_EQUAL, 0, 0xFF if self._sets_on["real"] else VIRTUAL_BITS)
        GL.glStencilOp(GL.GL_KEEP, GL.GL_KEEP, GL.GL_KEEP)
        GL.glDepthFunc(GL.GL_LEQUAL)
        GL.glEnable(GL.GL_BLEND)
        GL.glBlendFuncSeparate(GL.GL_ONE, GL.GL_ONE, GL.GL_ZERO, GL.GL_ONE)
        po = self.p_object
        po.use()
        po.set_uniform("pass_kind", 1)
        po.set_uniform("ks", self.ks)
        if self.ks > 0:
            po.set_uniform("shininess", self.shininess)
            po.set_uniform("eye", np.asarray(self.scene.camera.world_from_camera)[:3, 3])
        self._draw_objects(po)
        GL.glDisable(GL.GL_BLEND)
