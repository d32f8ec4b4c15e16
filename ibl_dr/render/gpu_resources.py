"""The renderer's GPU resources: the probes' SH9 3D textures, the shadow-volume vertex buffers,
the fallback shadow maps and camera-space image textures.

Probes: 7 RGBA32F 3D textures of the 27 coefficients ``Â_l · SH9_C · L`` (Ramamoorthi &
Hanrahan 2001; constants from :mod:`ibl_dr.core.envmap`) times the probe weight ``v``, and ``v``;
hardware trilinear filtering gives the renormalised interpolation of Jensen et al. (2006)'s
irradiance volume. Shadow volumes: homogeneous ``(N, 4)`` float32 triangles, ``w = 0`` at
infinity (Everitt & Kilgard 2002). Shadow maps: orthographic along ``l``, depth in ``[0, 1]``,
``sm_from_world`` 4×4 to the map's ``[0, 1]³``. Images: row 0 at the top (GL rows bottom-up).
"""

from __future__ import annotations

import ctypes

import numpy as np

from ibl_dr.core import gl as G
from ibl_dr.core.envmap import A_HAT, SH9_C
from ibl_dr.core.gl_draw import ShaderProgram
from ibl_dr.render.frame import light_basis


class ProbeTextures:
    """The probe grid's SH9 coefficients as 7 RGBA32F 3D textures (27 coefficients premultiplied
    by ``Â_l`` and the basis constants, times the probe weight ``v``, and ``v`` itself):
    hardware trilinear filtering of ``v·L`` and ``v`` gives the renormalised interpolation of
    :func:`ibl_dr.lighting.volume.trilinear_weights`. ``v = 1`` for valid probes; a flagged probe
    holds its nearest valid probe's coefficients at ``v = 1e−6``, so it is never read beside a valid
    one and a point all of whose corners are flagged reads its neighbours."""

    def __init__(self, layout):
        self.layout = layout
        nx, ny, nz = layout.shape
        self.shape = (nx, ny, nz)
        self.v = np.where(layout.valid, 1.0, 1e-6)
        src = np.arange(layout.n_probes)
        if (~layout.valid).any() and layout.valid.any():
            vp, tree = layout.valid_tree
            bad = np.flatnonzero(~layout.valid)
            src[bad] = vp[tree.query(layout.positions[bad])[1]]
        self.src = src
        self.ids = [int(t) for t in np.atleast_1d(G.GL.glGenTextures(7))]
        for t in self.ids:
            G.GL.glBindTexture(G.GL.GL_TEXTURE_3D, t)
            for key in (G.GL.GL_TEXTURE_MIN_FILTER, G.GL.GL_TEXTURE_MAG_FILTER):
                G.GL.glTexParameteri(G.GL.GL_TEXTURE_3D, key, G.GL.GL_LINEAR)
            for key in (G.GL.GL_TEXTURE_WRAP_S, G.GL.GL_TEXTURE_WRAP_T, G.GL.GL_TEXTURE_WRAP_R):
                G.GL.glTexParameteri(G.GL.GL_TEXTURE_3D, key, G.GL.GL_CLAMP_TO_EDGE)
            G.GL.glTexImage3D(
                G.GL.GL_TEXTURE_3D, 0, G.GL.GL_RGBA32F, nz, ny, nx, 0, G.GL.GL_RGBA,
                G.GL.GL_FLOAT, None,
            )  # fmt: skip
        G.GL.glBindTexture(G.GL.GL_TEXTURE_3D, 0)

    def upload(self, coeffs: np.ndarray) -> None:
        """Upload ``coeffs`` ``(P, 9, 3)``."""
        P = self.layout.n_probes
        if coeffs.shape != (P, 9, 3):
            raise ValueError(f"probe coefficients must be ({P}, 9, 3), got {coeffs.shape}")
        c = coeffs[self.src] * (A_HAT * SH9_C)[None, :, None]
        data = np.empty((P, 28), np.float32)
        data[:, :27] = (c * self.v[:, None, None]).reshape(P, 27)
        data[:, 27] = self.v
        nx, ny, nz = self.shape
        vol = data.reshape(nx, ny, nz, 7, 4)
        for t, tex in enumerate(self.ids):
            G.GL.glBindTexture(G.GL.GL_TEXTURE_3D, tex)
            G.GL.glTexSubImage3D(
                G.GL.GL_TEXTURE_3D, 0, 0, 0, 0, nz, ny, nx, G.GL.GL_RGBA, G.GL.GL_FLOAT,
                np.ascontiguousarray(vol[..., t, :]),
            )  # fmt: skip
        G.GL.glBindTexture(G.GL.GL_TEXTURE_3D, 0)

    def bind(self, prog: ShaderProgram, first_unit: int) -> None:
        for t, tex in enumerate(self.ids):
            G.GL.glActiveTexture(G.GL.GL_TEXTURE0 + first_unit + t)
            G.GL.glBindTexture(G.GL.GL_TEXTURE_3D, tex)
        prog.set_uniform("probe_tex", np.arange(first_unit, first_unit + 7))
        prog.set_uniform("probe_origin", self.layout.origin)
        prog.set_uniform("probe_spacing", np.broadcast_to(self.layout.spacing, (3,)))
        prog.set_uniform("probe_shape", np.asarray(self.shape, dtype=np.float64))
        G.GL.glActiveTexture(G.GL.GL_TEXTURE0)

    def delete(self) -> None:
        G.GL.glDeleteTextures(len(self.ids), self.ids)


class VolumeBuffer:
    """Homogeneous triangle vertices ``(N, 4)`` of the shadow volumes of one caster set."""

    def __init__(self):
        self.vao = int(G.GL.glGenVertexArrays(1))
        self.vbo = int(G.GL.glGenBuffers(1))
        self.count = 0
        G.GL.glBindVertexArray(self.vao)
        G.GL.glBindBuffer(G.GL.GL_ARRAY_BUFFER, self.vbo)
        G.GL.glEnableVertexAttribArray(0)
        G.GL.glVertexAttribPointer(0, 4, G.GL.GL_FLOAT, G.GL.GL_FALSE, 0, ctypes.c_void_p(0))
        G.GL.glBindVertexArray(0)

    def upload(self, verts: np.ndarray) -> None:
        self.count = len(verts)
        G.GL.glBindBuffer(G.GL.GL_ARRAY_BUFFER, self.vbo)
        if self.count:
            G.GL.glBufferData(G.GL.GL_ARRAY_BUFFER, verts.nbytes, verts, G.GL.GL_DYNAMIC_DRAW)
        G.GL.glBindBuffer(G.GL.GL_ARRAY_BUFFER, 0)

    def draw(self) -> None:
        if self.count:
            G.GL.glBindVertexArray(self.vao)
            G.GL.glDrawArrays(G.GL.GL_TRIANGLES, 0, self.count)
            G.GL.glBindVertexArray(0)

    def delete(self) -> None:
        G.GL.glDeleteBuffers(1, [self.vbo])
        G.GL.glDeleteVertexArrays(1, [self.vao])


class ShadowMap:
    """Orthographic depth map along ``l`` of some casters (those that are not closed)."""

    def __init__(self, meshes: list, size: int):
        self.meshes = meshes  # MeshBuffers
        self.points = np.concatenate([m_pts for _, m_pts in meshes]) if meshes else None
        self.size = size
        self.tex = int(G.GL.glGenTextures(1))
        G.GL.glBindTexture(G.GL.GL_TEXTURE_2D, self.tex)
        G.GL.glTexImage2D(
            G.GL.GL_TEXTURE_2D, 0, G.GL.GL_DEPTH_COMPONENT32F, size, size, 0,
            G.GL.GL_DEPTH_COMPONENT, G.GL.GL_FLOAT, None,
        )  # fmt: skip
        for key in (G.GL.GL_TEXTURE_MIN_FILTER, G.GL.GL_TEXTURE_MAG_FILTER):
            G.GL.glTexParameteri(G.GL.GL_TEXTURE_2D, key, G.GL.GL_NEAREST)
        for key in (G.GL.GL_TEXTURE_WRAP_S, G.GL.GL_TEXTURE_WRAP_T):
            G.GL.glTexParameteri(G.GL.GL_TEXTURE_2D, key, G.GL.GL_CLAMP_TO_EDGE)
        G.GL.glBindTexture(G.GL.GL_TEXTURE_2D, 0)
        self.fbo = int(G.GL.glGenFramebuffers(1))
        G.GL.glBindFramebuffer(G.GL.GL_FRAMEBUFFER, self.fbo)
        G.GL.glFramebufferTexture2D(
            G.GL.GL_FRAMEBUFFER, G.GL.GL_DEPTH_ATTACHMENT, G.GL.GL_TEXTURE_2D, self.tex, 0
        )
        G.GL.glDrawBuffer(G.GL.GL_NONE)
        G.GL.glReadBuffer(G.GL.GL_NONE)
        status = int(G.GL.glCheckFramebufferStatus(G.GL.GL_FRAMEBUFFER))
        G.GL.glBindFramebuffer(G.GL.GL_FRAMEBUFFER, 0)
        if status != G.GL.GL_FRAMEBUFFER_COMPLETE:
            raise G.BackendError(f"shadow-map framebuffer incomplete ({hex(status)})")
        self.clip_from_world = np.eye(4)
        self.sm_from_world = np.eye(4)
        self.texel_m = 0.0

    def render(self, prog: ShaderProgram, l: np.ndarray) -> None:
        """Render the casters' depth along ``l`` (bounds fitted to them, 1 % margin)."""
        Rm = light_basis(l)
        q = self.points @ Rm.T  # (u, v, along l)
        lo, hi = q.min(axis=0), q.max(axis=0)
        pad = 0.01 * (hi - lo).max() + 1e-3
        lo[:2] -= pad
        hi[:2] += pad
        self.texel_m = float((hi[:2] - lo[:2]).max() / self.size)
        # ortho: x, y → [−1, 1]; depth = distance away from the sun, casters in [0, 0.5]
        d_lo, d_hi = -hi[2] - pad, -lo[2] + pad
        d_far = d_lo + 2 * (d_hi - d_lo)
        M = np.eye(4)
        M[:3, :3] = Rm
        S = np.eye(4)
        S[0, 0], S[0, 3] = 2 / (hi[0] - lo[0]), -(hi[0] + lo[0]) / (hi[0] - lo[0])
        S[1, 1], S[1, 3] = 2 / (hi[1] - lo[1]), -(hi[1] + lo[1]) / (hi[1] - lo[1])
        # camera-space z = q_l; distance away from sun = −q_l ∈ [d_lo, d_far] → NDC z ∈ [−1, 1]
        S[2, 2], S[2, 3] = -2 / (d_far - d_lo), -(d_far + d_lo) / (d_far - d_lo)
        self.clip_from_world = S @ M
        B = np.eye(4)
        B[:3, :3] *= 0.5
        B[:3, 3] = 0.5
        self.sm_from_world = B @ self.clip_from_world
        G.GL.glBindFramebuffer(G.GL.GL_FRAMEBUFFER, self.fbo)
        G.GL.glViewport(0, 0, self.size, self.size)
        G.GL.glDepthMask(G.GL.GL_TRUE)
        G.GL.glClearDepth(1.0)
        G.GL.glClear(G.GL.GL_DEPTH_BUFFER_BIT)
        G.GL.glEnable(G.GL.GL_DEPTH_TEST)
        G.GL.glDepthFunc(G.GL.GL_LESS)
        G.GL.glDisable(G.GL.GL_CULL_FACE)
        prog.set_uniform("clip_from_world", self.clip_from_world)
        for mb, _ in self.meshes:
            mb.draw()
        G.GL.glBindFramebuffer(G.GL.GL_FRAMEBUFFER, 0)

    def delete(self) -> None:
        G.GL.glDeleteFramebuffers(1, [self.fbo])
        G.GL.glDeleteTextures(1, [self.tex])


def image_texture(img: np.ndarray) -> int:
    """A float 2D texture of a camera-space image ``(H, W, 1 | 3)`` (row 0 at the top; GL rows
    run bottom-up), nearest filtering; returns its id."""
    GL = G.GL
    fmt = {1: (GL.GL_R32F, GL.GL_RED), 3: (GL.GL_RGB32F, GL.GL_RGB)}[img.shape[2]]
    tex = int(GL.glGenTextures(1))
    GL.glBindTexture(GL.GL_TEXTURE_2D, tex)
    GL.glPixelStorei(GL.GL_UNPACK_ALIGNMENT, 1)
    data = np.ascontiguousarray(img[::-1], dtype=np.float32)
    h, w = img.shape[:2]
    GL.glTexImage2D(GL.GL_TEXTURE_2D, 0, fmt[0], w, h, 0, fmt[1], GL.GL_FLOAT, data)
    for key in (GL.GL_TEXTURE_MIN_FILTER, GL.GL_TEXTURE_MAG_FILTER):
        GL.glTexParameteri(GL.GL_TEXTURE_2D, key, GL.GL_NEAREST)
    GL.glBindTexture(GL.GL_TEXTURE_2D, 0)
    return tex


def albedo_texture(tex: np.ndarray) -> int:
    """A float RGB texture of an object's linear base colour ``(h, w, 3)`` (row 0 at v = 1),
    bilinear and repeating like Mitsuba's ``bitmap`` (:mod:`ibl_dr.mitsuba.build`), so that
    ``texture(t, uv)`` reads it at the mesh's ``uv`` (v up); returns its id."""
    GL = G.GL
    t = image_texture(np.asarray(tex, np.float32))
    GL.glBindTexture(GL.GL_TEXTURE_2D, t)
    for key in (GL.GL_TEXTURE_MIN_FILTER, GL.GL_TEXTURE_MAG_FILTER):
        GL.glTexParameteri(GL.GL_TEXTURE_2D, key, GL.GL_LINEAR)
    for key in (GL.GL_TEXTURE_WRAP_S, GL.GL_TEXTURE_WRAP_T):
        GL.glTexParameteri(GL.GL_TEXTURE_2D, key, GL.GL_REPEAT)
    GL.glBindTexture(GL.GL_TEXTURE_2D, 0)
    return t
