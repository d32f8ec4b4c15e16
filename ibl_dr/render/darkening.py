"""Step 6 of a frame: the real surfaces' darkening factor ``k`` where the virtual objects take
light from them (Jensen, Andersen & Madsen 2006), hard or averaged over sun samples.

In the objects' sun shadow (in a virtual volume, not flagged real-shadowed) the background is
multiplied by the paper's ``k = Pa/(Pa + Pd)`` or the normal-aware
``k = 1 − a·a_share − d_share`` with ``B = c·Pa + b·Pd + f_r·Pd·max(n·l, 0)``: ``c`` the camera
G-buffer's sky weight, ``b`` the sun-bounce basis, ``a`` the objects' sky occlusion (RGB) and
``f_r``, ``f_v`` the sun samples' shares outside every real volume and in a virtual one alone.
Factors are unitless; the textures are camera pixels, GL rows bottom-up. :class:`DarkeningPasses`
is a mixin of :class:`~ibl_dr.render.realtime.RealtimeRenderer` (with
:class:`~ibl_dr.render.passes.ScenePasses`) and reads its GL state.
"""

from __future__ import annotations

import numpy as np

from ibl_dr.core import gl as G
from ibl_dr.core.gl_draw import ShaderProgram
from ibl_dr.render.composite import REAL_FLAG, VIRTUAL_BITS
from ibl_dr.render.frame import window_union


class DarkeningPasses:
    """The darkening of real surfaces (hard, soft, sky occlusion) and the sun samples' shares."""

    def _darken(self, Pa, Pd, l, *, sun: bool, soft: bool = False) -> None:
        """The background factors ``k`` on the real surfaces (step 6, module docstring): in the
        objects' sun shadow (stencil count ≠ 0 and not flagged; or stencil 0 and in a
        shadow-map caster's shadow) and, with the sky occlusion on, everywhere else near the
        objects (sunlit: stencil 0; real-shadowed: flagged; no sun: all). ``soft``: one pass
        over every real pixel from the sun samples' ``f_r``, ``f_v`` (:meth:`_darken_soft`)."""
        GL = G.GL
        self._bind_darkening(Pa, Pd if sun else np.zeros(3), l, soft=soft)
        GL.glDepthFunc(GL.GL_LEQUAL)
        if soft:  # every real pixel: k = 1 where neither f_v nor the occlusion changes it
            GL.glDisable(GL.GL_STENCIL_TEST)
            GL.glColorMask(GL.GL_TRUE, GL.GL_TRUE, GL.GL_TRUE, GL.GL_TRUE)
            self._draw_darkening(state=0, shadow_map=False)
            GL.glEnable(GL.GL_STENCIL_TEST)
            return
        if not sun:  # the sky occlusion alone, every real pixel
            GL.glDisable(GL.GL_STENCIL_TEST)
            GL.glColorMask(GL.GL_TRUE, GL.GL_TRUE, GL.GL_TRUE, GL.GL_FALSE)
            self._occlusion_window(True)
            self._draw_darkening(state=2, shadow_map=False)
            self._occlusion_window(False)
            GL.glColorMask(GL.GL_TRUE, GL.GL_TRUE, GL.GL_TRUE, GL.GL_TRUE)
            return
        GL.glStencilOp(GL.GL_KEEP, GL.GL_KEEP, GL.GL_KEEP)
        # clear the count where flagged: then count ≠ 0 means in a virtual volume, not flagged
        self._stencil_quad(GL.GL_EQUAL, REAL_FLAG, REAL_FLAG, VIRTUAL_BITS)
        GL.glColorMask(GL.GL_TRUE, GL.GL_TRUE, GL.GL_TRUE, GL.GL_FALSE)
        GL.glStencilMask(0x00)
        sm_virtual = self.shadow_maps["virtual"] is not None and self._sets_on["virtual"]
        if self._sets_on["virtual"]:
            GL.glStencilFunc(GL.GL_LESS, 0, VIRTUAL_BITS)
            self._draw_darkening(state=0, shadow_map=False)
            if sm_virtual:  # shadow-map casters: stencil exactly 0, in the virtual map's shadow
                GL.glStencilFunc(GL.GL_EQUAL, 0, 0xFF)
                self._draw_darkening(state=0, shadow_map=True)
        if self.occlusion:
            self._occlusion_window(True)
            GL.glStencilFunc(GL.GL_EQUAL, 0, 0xFF)  # sunlit (shadow-map shadows excluded)
            self._draw_darkening(state=1, shadow_map=sm_virtual)
            GL.glStencilFunc(GL.GL_EQUAL, REAL_FLAG, REAL_FLAG)  # in real shadow
            self._draw_darkening(state=2, shadow_map=False)
            self._occlusion_window(False)
        GL.glColorMask(GL.GL_TRUE, GL.GL_TRUE, GL.GL_TRUE, GL.GL_TRUE)

    def _bind_darkening(self, Pa, Pd, l, *, soft: bool) -> None:
        """The darkening program made current with the frame's ``Pa``, ``Pd`` (0 without sun),
        ``l`` and its textures: ``c`` (unit 0), the shadow maps (1, 2), ``a`` (3), ``b`` (4) and
        the sun samples' shares (5)."""
        GL = G.GL
        pdk = self.p_darken
        pdk.use()
        pdk.set_uniform("clip_from_world", self.clip_from_world)
        pdk.set_uniform("mode", 0 if self.darkening == "normal" else 1)
        pdk.set_uniform("Pa", Pa)
        pdk.set_uniform("Pd", Pd)
        pdk.set_uniform("light_dir", l)
        GL.glActiveTexture(GL.GL_TEXTURE0)
        GL.glBindTexture(GL.GL_TEXTURE_2D, self.c_tex)
        pdk.set_uniform("c_tex", 0)
        GL.glActiveTexture(GL.GL_TEXTURE3)
        GL.glBindTexture(GL.GL_TEXTURE_2D, self.ao_tex)
        GL.glActiveTexture(GL.GL_TEXTURE0)
        pdk.set_uniform("ao_tex", 3)
        GL.glActiveTexture(GL.GL_TEXTURE4)
        GL.glBindTexture(GL.GL_TEXTURE_2D, self.b_tex)
        GL.glActiveTexture(GL.GL_TEXTURE0)
        pdk.set_uniform("b_tex", 4)
        GL.glActiveTexture(GL.GL_TEXTURE5)
        GL.glBindTexture(GL.GL_TEXTURE_2D, self.f_tex)
        GL.glActiveTexture(GL.GL_TEXTURE0)
        pdk.set_uniform("f_tex", 5)
        pdk.set_uniform("soft", 1 if soft else 0)
        pdk.set_uniform("occlusion_on", 1 if self.occlusion else 0)
        pdk.set_uniform("viewport", np.array([self.fbo.width, self.fbo.height], np.float64))
        self._bind_shadow_maps(pdk, 1)

    def _darken_soft(self, Pa, Pd, l) -> None:
        """Step 6 with sun samples: one darkening pass over the window of the sun samples'
        shares (:meth:`_soft_shares`, rebuilt when the sun has moved) and of the occlusion,
        ``k = 1 − a·a_share − f_v·d_share`` with ``B = c·Pa + b·Pd + f_r·Pd·max(n·l, 0)``: the
        mean of the samples' own ``k`` (every term but ``f_v``'s is the same for all samples),
        so a point in a real caster's penumbra loses to the objects only the sun the real
        scene leaves it."""
        if self._soft_stale:  # over the whole frame: its window is read from them
            G.GL.glDisable(G.GL.GL_SCISSOR_TEST)
            self._soft_shares()
            self._soft_stale = False
        box = window_union(self._soft_box, self.ao_box if self.occlusion else None)
        if box is None:
            self._frame_scissor()
            return
        self._frame_scissor(box)
        self._darken(Pa, Pd, l, sun=True, soft=True)
        self._frame_scissor()

    def _soft_shares(self) -> None:
        """The sun samples' shares into ``f_tex``, functions of the sun alone (the camera and
        the geometry are fixed). Per sample, its real volumes counted (``1/n`` onto ``f_r``,
        the alpha, outside them) then flagged, and its virtual volumes counted afresh (``1/n``
        onto ``f_v``, the red, in one and not flagged, or in a virtual shadow map's shadow
        where the stencil is 0). ``_soft_box``: the window (x, y, w, h, GL rows) of the
        ``f_v > 0`` pixels, None where there are none. The real surfaces are left as cleared."""
        GL = G.GL
        n = len(self.soft_volumes)
        pw = self.p_weight
        pw.use()
        pw.set_uniform("clip_from_world", self.clip_from_world)
        GL.glDisable(GL.GL_STENCIL_TEST)
        self._add_weight(pw, 0.0, (GL.GL_TRUE, GL.GL_TRUE), blend=False)  # f_v, f_r from 0
        GL.glEnable(GL.GL_STENCIL_TEST)
        sm_virtual = self.shadow_maps["virtual"] is not None
        if sm_virtual:
            self.p_weight_sm.use()
            self.p_weight_sm.set_uniform("clip_from_world", self.clip_from_world)
            self._bind_shadow_maps(self.p_weight_sm, 1)
        red, alpha = (GL.GL_TRUE, GL.GL_FALSE), (GL.GL_FALSE, GL.GL_TRUE)
        for real, virtual in self.soft_volumes:
            self._clear_stencil_for_volumes()
            self._draw_volumes(real, 0xFF)
            GL.glDisable(GL.GL_DEPTH_CLAMP)
            GL.glStencilFunc(GL.GL_EQUAL, 0, VIRTUAL_BITS)  # outside this sample's volumes
            self._add_weight(pw, 1.0 / n, alpha)
            # in a real volume of this sample → exactly the flag
            self._stencil_quad(GL.GL_LESS, REAL_FLAG, VIRTUAL_BITS, 0xFF)
            GL.glDepthFunc(GL.GL_LESS)
            GL.glEnable(GL.GL_DEPTH_CLAMP)
            self._draw_volumes(virtual, VIRTUAL_BITS)
            GL.glDisable(GL.GL_DEPTH_CLAMP)
            # the count cleared where flagged: count ≠ 0 is in the objects' shadow alone
            self._stencil_quad(GL.GL_EQUAL, REAL_FLAG, REAL_FLAG, VIRTUAL_BITS)
            GL.glStencilFunc(GL.GL_LESS, 0, VIRTUAL_BITS)
            self._add_weight(pw, 1.0 / n, red)
            if sm_virtual:
                GL.glStencilFunc(GL.GL_EQUAL, 0, 0xFF)
                self._add_weight(self.p_weight_sm, 1.0 / n, red)
        GL.glBindTexture(GL.GL_TEXTURE_2D, self.f_tex)
        GL.glCopyTexSubImage2D(GL.GL_TEXTURE_2D, 0, 0, 0, 0, 0, self.fbo.width, self.fbo.height)
        GL.glBindTexture(GL.GL_TEXTURE_2D, 0)
        # the objects' own red is counted in too: a window a little larger, never smaller
        ys, xs = np.nonzero(self.fbo.read_red()[::-1] > 0)  # GL rows
        self._soft_box = (
            (int(xs.min()), int(ys.min()), int(np.ptp(xs)) + 1, int(np.ptp(ys)) + 1)
            if len(ys)
            else None
        )
        GL.glDisable(GL.GL_STENCIL_TEST)
        self._add_weight(pw, 1.0, red, blend=False)  # back to the cleared (1, 1, 1, 0)
        self._add_weight(pw, 0.0, alpha, blend=False)
        GL.glEnable(GL.GL_STENCIL_TEST)

    def _add_weight(self, prog: ShaderProgram, weight: float, channels, *, blend=True) -> None:
        """``weight`` added (or with ``blend`` False, written) onto the ``channels`` (red,
        alpha) ``(GLboolean, GLboolean)`` of the real surfaces where the stencil test set by
        the caller passes."""
        GL = G.GL
        GL.glStencilOp(GL.GL_KEEP, GL.GL_KEEP, GL.GL_KEEP)
        GL.glStencilMask(0x00)
        GL.glColorMask(channels[0], GL.GL_FALSE, GL.GL_FALSE, channels[1])
        GL.glDepthFunc(GL.GL_LEQUAL)
        if blend:
            GL.glEnable(GL.GL_BLEND)
            GL.glBlendFunc(GL.GL_ONE, GL.GL_ONE)
        prog.use()
        prog.set_uniform("weight", weight)
        for b in self.real_buf:
            b.draw()
        GL.glDisable(GL.GL_BLEND)

    def _occlusion_window(self, on: bool) -> None:
        """Scissor the occlusion passes to the window of the occlusion's nonzero pixels."""
        self._frame_scissor(self.ao_box if on else None)

    def _draw_darkening(self, *, state: int, shadow_map: bool) -> None:
        pdk = self.p_darken
        pdk.use()
        pdk.set_uniform("state", state)
        pdk.set_uniform("use_shadow_map", 1 if shadow_map else 0)
        for b in self.real_buf:
            b.draw()
