"""Real-time rendering of virtual objects into a camera frame: Phong sun, irradiance-volume
ambient, stencil shadow volumes in the paper's two sets, compositing.

Reference: T. Jensen, M. S. Andersen and C. B. Madsen, "Real-time image based lighting for
outdoor augmented reality under dynamically changing illumination conditions", GRAPP 2006.

Per frame, into one :class:`~ibl_dr.core.gl.FloatFramebuffer` (RGBA32F + D24S8), the passes

1. **Depth** of the real scene model (phantom geometry: depth only, so real objects occlude
   virtual ones) and of the virtual objects.
2. **Ambient** of the virtual objects: ``ρ/π · E(x, n)`` from the irradiance volume's SH9
   probes (a 3D texture; per vertex as in the paper, or per pixel), ``α = 1`` (coverage).
3. **Real shadow volumes** (closed real casters) counted by depth-fail (Everitt & Kilgard
   2002); every pixel inside one is flagged (stencil bit 7).
4. **Virtual shadow volumes** (closed virtual casters) counted in stencil bits 0–6.
5. **Sun** on the virtual objects where the stencil is 0 (in no volume of either set: real
   casters shadow virtual ones, virtual ones shadow themselves and each other), additively:
   ``ρ/π · Pd · max(n·l, 0)``.
6. **Darkening of real surfaces** inside a virtual volume but not flagged real-shadowed: the
   background is multiplied by ``k`` — the paper's ``Pa/(Pa + Pd)`` or the normal-aware
   ``c·Pa / (c·Pa + Pd·max(n·l, 0))`` with the sky weight ``c`` of the camera G-buffer and the
   surface normal (:data:`DARKENING`).

Casters that are not closed 2-manifolds (after the repair in
:func:`~ibl_dr.render.shadow_volume.prepare_caster`) cast through a shadow map instead (one per
set, orthographic along ``l``), logged; a planar real surface with the camera and the probe
region in front of it (the ground) casts nothing visible and is left out.

The colour target holds, per pixel, ``rgb`` = the object's radiance where ``α = 1`` and the
darkening factor ``k`` (1 where none) where ``α = 0``; the composite over the background ``B``
is then ``rgb · (α + (1 − α)·B)`` (:func:`composite`). Radiance in the unit of ``Pa``/``Pd``
over sr (docs/CONVENTIONS.md).

**Supersampling** (``supersample = s > 1``): the passes run at ``s×`` the camera's resolution
(the per-pixel inputs — sky weight, occlusion, bounce — looked up at the camera pixel a sample
falls in) and each camera pixel averages its ``s × s`` samples. The average of the composite is
exact in a premultiplied form: with the samples' ``(rgb, α)``, ``P = mean(rgb·α)`` (the
objects' radiance times their coverage) and ``K = mean(rgb·(1 − α))`` (the background's
factor), the pixel is ``P + K·B`` (:meth:`RenderResult.composite`) — antialiased object
silhouettes and shadow edges, which a per-pixel ``(rgb, α)`` cannot hold where an object edge
and a shadow edge share a pixel.

**Soft shadows** (``sun_samples = K > 1``): the virtual objects' shadow on the real scene
averaged over ``K`` directions on the sun's disc (:data:`SUN_RADIUS_DEG`), each with its own
real and virtual volumes: when the sun moves, per sample, the share ``f_r`` of the disc outside
every real volume and ``f_v`` in a virtual one and no real one (:meth:`RealtimeRenderer.
_soft_shares`, functions of the sun alone); then every frame one darkening pass with them
(:meth:`RealtimeRenderer._darken_soft`). The objects' own sun (step 5) stays the hard one of
the disc's centre.
"""

from __future__ import annotations

import ctypes
import logging
import math
import time
from dataclasses import dataclass, field

import numpy as np

from ibl_dr.core import gl as G
from ibl_dr.core.conventions import SUN_RADIUS_DEG
from ibl_dr.core.envmap import A_HAT
from ibl_dr.core.kernels import resolve
from ibl_dr.render.shadow_volume import Caster, prepare_caster, shadow_volume
from ibl_dr.scene.spec import surface_mesh, virtual_mesh

log = logging.getLogger(__name__)

LOOKUPS = ("vertex", "pixel")
#: How far (degrees) the sun moves before the self-occlusion's sun fill is recomputed: it is
#: smooth in ``l`` (an average over the occluders' normals), unlike the shadow volumes.
FILL_THRESHOLD_DEG = 0.5
#: Samples per side of a camera pixel (:class:`RealtimeRenderer` ``supersample``).
SUPERSAMPLES = (1, 2, 3, 4)
DARKENING = ("normal", "paper")
_REAL_FLAG = 0x80
_VIRTUAL_BITS = 0x7F
#: SH9 basis constants (R&H 2001), folded with Â_l into the uploaded coefficients.
_SH_C = np.array(
    [
        0.5 / math.sqrt(math.pi),
        math.sqrt(3 / (4 * math.pi)),
        math.sqrt(3 / (4 * math.pi)),
        math.sqrt(3 / (4 * math.pi)),
        0.5 * math.sqrt(15 / math.pi),
        0.5 * math.sqrt(15 / math.pi),
        0.25 * math.sqrt(5 / math.pi),
        0.5 * math.sqrt(15 / math.pi),
        0.25 * math.sqrt(15 / math.pi),
    ]
)


# --------------------------------------------------------------------------- GLSL

_PROBE_GLSL = """
uniform sampler3D probe_tex[7];
uniform vec3 probe_origin;    // m, probe (0, 0, 0)
uniform vec3 probe_spacing;   // m
uniform vec3 probe_shape;     // (nx, ny, nz)
vec3 probe_irradiance(vec3 p, vec3 n) {
    // grid coordinates clamped to the region; texture axes (s, t, r) = (z, y, x)
    vec3 u = clamp((p - probe_origin) / probe_spacing, vec3(0.0), probe_shape - 1.0);
    vec3 tc = (u.zyx + 0.5) / probe_shape.zyx;
    vec4 t0 = texture(probe_tex[0], tc), t1 = texture(probe_tex[1], tc);
    vec4 t2 = texture(probe_tex[2], tc), t3 = texture(probe_tex[3], tc);
    vec4 t4 = texture(probe_tex[4], tc), t5 = texture(probe_tex[5], tc);
    vec4 t6 = texture(probe_tex[6], tc);
    float c[28] = float[28](t0.x, t0.y, t0.z, t0.w, t1.x, t1.y, t1.z, t1.w, t2.x, t2.y, t2.z,
                            t2.w, t3.x, t3.y, t3.z, t3.w, t4.x, t4.y, t4.z, t4.w, t5.x, t5.y,
                            t5.z, t5.w, t6.x, t6.y, t6.z, t6.w);
    float wsum = c[27];
    float y[9] = float[9](1.0, n.y, n.z, n.x, n.x * n.y, n.y * n.z, 3.0 * n.z * n.z - 1.0,
                          n.x * n.z, n.x * n.x - n.y * n.y);
    vec3 E = vec3(0.0);
    for (int k = 0; k < 9; ++k) E += y[k] * vec3(c[3 * k], c[3 * k + 1], c[3 * k + 2]);
    return E / wsum;
}
"""

_DEPTH_VS = """#version 330 core
layout(location = 0) in vec3 position;
uniform mat4 clip_from_world;
void main() { gl_Position = clip_from_world * vec4(position, 1.0); }
"""
_DEPTH_FS = """#version 330 core
void main() {}
"""

_OBJECT_VS = (
    """#version 330 core
layout(location = 0) in vec3 position;
layout(location = 1) in vec3 normal;
layout(location = 2) in vec4 visibility;  // rgb: own occlusion of the ambient (1: none)
layout(location = 3) in vec4 fill;        // rgb: the sun's light via nearby surfaces, per Pd
layout(location = 4) in vec4 offset;      // rgb: irradiance added to the ambient (frame's)
uniform mat4 clip_from_world;
uniform int per_vertex;
out vec3 v_pos;
out vec3 v_nrm;
out vec3 v_E;
out vec3 v_vis;
out vec3 v_fill;
out vec3 v_offset;
"""
    + _PROBE_GLSL
    + """
void main() {
    v_pos = position;
    v_nrm = normal;
    v_vis = visibility.rgb;
    v_fill = fill.rgb;
    v_offset = offset.rgb;
    v_E = per_vertex == 1 ? probe_irradiance(position, normalize(normal)) : vec3(0.0);
    gl_Position = clip_from_world * vec4(position, 1.0);
}
"""
)

_SHADOW_MAP_GLSL = """
uniform sampler2D sm_tex[2];      // 0: virtual casters, 1: real casters
uniform mat4 sm_from_world[2];    // to [0, 1]^3 of each map
uniform int sm_on[2];
uniform float sm_bias;            // in map depth units
float sm_lit(int k, vec3 p) {
    if (sm_on[k] == 0) return 1.0;
    vec4 q = sm_from_world[k] * vec4(p, 1.0);
    if (any(lessThan(q.xy, vec2(0.0))) || any(greaterThan(q.xy, vec2(1.0)))) return 1.0;
    float d = k == 0 ? texture(sm_tex[0], q.xy).r : texture(sm_tex[1], q.xy).r;
    return clamp(q.z, 0.0, 1.0) - sm_bias > d ? 0.0 : 1.0;
}
"""

_OBJECT_FS = (
    """#version 330 core
in vec3 v_pos;
in vec3 v_nrm;
in vec3 v_E;
in vec3 v_vis;
in vec3 v_fill;
in vec3 v_offset;
uniform int sun_fill_on;      // the sun's light via nearby surfaces on the ambient pass
uniform int per_vertex;
uniform int pass_kind;        // 0: ambient, 1: sun
uniform vec3 albedo;          // ρ
uniform vec3 Pd;              // sun irradiance (normal incidence)
uniform vec3 light_dir;       // l, unit, toward the sun
uniform float sm_normal_offset;
uniform vec3 eye;             // camera position, m
uniform float ks;             // specular albedo (0: diffuse only)
uniform float shininess;      // Blinn-Phong exponent
out vec4 frag;
"""
    + _PROBE_GLSL
    + _SHADOW_MAP_GLSL
    + """
void main() {
    vec3 n = normalize(v_nrm);
    if (!gl_FrontFacing) n = -n;
    if (pass_kind == 0) {
        vec3 E = (per_vertex == 1 ? v_E : probe_irradiance(v_pos, n)) * v_vis;
        if (sun_fill_on == 1) E += Pd * v_fill;
        E += v_offset;
        frag = vec4(albedo / 3.14159265358979 * E, 1.0);
    } else {
        float nl = max(dot(n, light_dir), 0.0);
        vec3 q = v_pos + sm_normal_offset * n;
        float s = sm_lit(0, q) * sm_lit(1, q);
        vec3 f = albedo / 3.14159265358979;
        if (ks > 0.0 && nl > 0.0) {  // normalised Blinn-Phong lobe
            vec3 h = normalize(light_dir + normalize(eye - v_pos));
            f += vec3(ks * (shininess + 8.0) / (8.0 * 3.14159265358979)
                      * pow(max(dot(n, h), 0.0), shininess));
        }
        frag = vec4(f * Pd * (nl * s), 0.0);
    }
}
"""
)

_VOLUME_VS = """#version 330 core
layout(location = 0) in vec4 position;   // homogeneous, w = 0 at infinity
uniform mat4 clip_from_world;
void main() { gl_Position = clip_from_world * position; }
"""

_QUAD_VS = """#version 330 core
void main() {
    vec2 p = vec2(float((gl_VertexID << 1) & 2), float(gl_VertexID & 2));
    gl_Position = vec4(2.0 * p - 1.0, 0.0, 1.0);
}
"""

_DARKEN_VS = G.WORLD_VERTEX_SHADER
#: A sun sample's share ``weight`` onto the channels the colour mask lets through (``f_r``:
#: alpha, ``f_v``: red); no discard, so the stencil test may run before it (llvmpipe).
_WEIGHT_FS = """#version 330 core
uniform float weight;
out vec4 frag;
void main() { frag = vec4(weight); }
"""
#: :data:`_WEIGHT_FS` where a shadow-map caster of the virtual set shades and the real set's
#: map does not (the objects' shadow through the fallback maps).
_WEIGHT_SM_FS = (
    """#version 330 core
in vec3 v_world;
in vec3 v_normal;
uniform float weight;
uniform float sm_normal_offset;
out vec4 frag;
"""
    + _SHADOW_MAP_GLSL
    + """
void main() {
    vec3 n = normalize(v_normal);
    if (!gl_FrontFacing) n = -n;
    vec3 q = v_world + sm_normal_offset * n;
    if (sm_lit(0, q) > 0.5 || sm_lit(1, q) < 0.5) discard;
    frag = vec4(weight);
}
"""
)
_DARKEN_FS = (
    """#version 330 core
in vec3 v_world;
in vec3 v_normal;
uniform int mode;               // 0: normal-aware, 1: paper
uniform int use_shadow_map;     // 1: darken only where the virtual shadow map says shadowed
uniform int state;              // 0: in the objects' sun shadow; 1: sunlit; 2: no sun
uniform int occlusion_on;       // 1: remove the objects' sky occlusion from the ambient
uniform sampler2D ao_tex;       // the objects' occlusion a (RGB), row 0 at the bottom
uniform int soft;               // 1: the sun samples' means from f_tex, every real pixel
uniform sampler2D f_tex;        // f_r (alpha), f_v (red), at the framebuffer's size
uniform sampler2D b_tex;        // camera-space sun-bounce basis b (RGB) of the current sun
uniform vec3 Pa;
uniform vec3 Pd;
uniform vec3 light_dir;
uniform sampler2D c_tex;        // camera G-buffer sky weight c (RGB), row 0 at the bottom
uniform vec2 viewport;
uniform float sm_normal_offset;
out vec4 frag;
"""
    + _SHADOW_MAP_GLSL
    + """
// the shares of the light without the objects, B = amb + fr·direct, that are the ambient's
// and the (whole) sun's
void shares(vec3 amb, vec3 direct, float fr, out vec3 a_share, out vec3 d_share) {
    vec3 B = amb + fr * direct;
    vec3 on = step(vec3(1e-30), B);
    a_share = mix(vec3(1.0), amb / max(B, vec3(1e-30)), on);
    d_share = on * direct / max(B, vec3(1e-30));
}

void main() {
    vec3 n = normalize(v_normal);
    if (!gl_FrontFacing) n = -n;
    float nl = dot(n, light_dir);
    vec2 uv = gl_FragCoord.xy / viewport;
    vec3 ao = occlusion_on == 1 ? texture(ao_tex, uv).rgb : vec3(0.0);
    if (soft == 1) {  // the mean over the sun samples of the k below
        vec4 f = texture(f_tex, uv);  // f_r: outside the real volumes; f_v: in the objects'
        if (f.r == 0.0 && all(equal(ao, vec3(0.0)))) { frag = vec4(1.0, 1.0, 1.0, 0.0); return; }
        if (mode == 1) {
            frag = vec4(1.0 - (nl > 0.0 ? f.r : 0.0) * Pd / max(Pa + Pd, vec3(1e-30)), 0.0);
            return;
        }
        vec3 a_share, d_share;
        shares(texture(c_tex, uv).rgb * Pa + texture(b_tex, uv).rgb * Pd, Pd * max(nl, 0.0),
               f.a, a_share, d_share);
        frag = vec4(1.0 - ao * a_share - f.r * d_share, 0.0);
        return;
    }
    vec3 q = v_world + sm_normal_offset * n;
    int st = state;
    if (st != 2 && nl <= 0.0) st = 2;  // facing away from the sun: ambient light only
    if (st == 0 && use_shadow_map == 1 && (sm_lit(0, q) > 0.5 || sm_lit(1, q) < 0.5)) discard;
    if (st == 1 && use_shadow_map == 1 && sm_lit(0, q) < 0.5 && sm_lit(1, q) > 0.5) discard;
    if (st != 0 && all(equal(ao, vec3(0.0)))) discard;  // nothing to change
    vec3 k;
    if (mode == 1) {
        k = Pa / max(Pa + Pd, vec3(1e-30));
    } else {
        // the light a blocked sun leaves: sky (c·Pa) and the sun's bounce off the scene (b·Pd)
        vec3 amb = texture(c_tex, uv).rgb * Pa + texture(b_tex, uv).rgb * Pd;
        vec3 direct = Pd * max(nl, 0.0);
        vec3 a_share, d_share;  // the real scene leaves all of the sun or none, by the state
        shares(amb, direct, st == 2 ? 0.0 : 1.0, a_share, d_share);
        if (st == 0)  // the sun blocked, and the hidden sky
            k = 1.0 - ao * a_share - d_share;
        else  // sunlit or real-shadowed: only the hidden sky
            k = 1.0 - ao * a_share;
    }
    frag = vec4(k, 0.0);
}
"""
)


# --------------------------------------------------------------------------- matrices


def clip_from_camera(camera, *, near: float = 0.05) -> np.ndarray:
    """OpenGL projection (4×4 float64) of a pinhole :class:`~ibl_dr.scene.spec.Camera` with its
    principal point, pixel centres as :func:`ibl_dr.offline.transport.camera_rays` (row 0 at the top
    of the image; GL window rows run bottom-up) and an **infinite** far plane (shadow volumes
    reach infinity: ``w = 0`` vertices project inside the frustum)."""
    w, h = camera.resolution
    eps = 1e-6
    P = np.zeros((4, 4))
    P[0, 0] = 2 * camera.fx / w
    P[0, 2] = 1 - 2 * camera.cx / w
    P[1, 1] = 2 * camera.fy / h
    P[1, 2] = 2 * camera.cy / h - 1
    P[2, 2] = eps - 1
    P[2, 3] = (eps - 2) * near
    P[3, 2] = -1.0
    return P


def sun_disc_directions(l: np.ndarray, n: int, radius_deg: float = SUN_RADIUS_DEG) -> np.ndarray:
    """``n`` unit directions ``(n, 3)`` spread evenly over the sun's disc of angular radius
    ``radius_deg`` about ``l`` (a Vogel spiral: equal areas, the ``i``-th at radius
    ``r·√((i + ½)/n)``, golden-angle steps); ``l`` itself for ``n = 1``."""
    B = light_basis(l)
    if n == 1:
        return B[2:3].copy()
    i = np.arange(n) + 0.5
    t = np.tan(np.radians(radius_deg)) * np.sqrt(i / n)
    phi = np.pi * (3.0 - np.sqrt(5.0)) * i
    d = B[2] + t[:, None] * (np.cos(phi)[:, None] * B[0] + np.sin(phi)[:, None] * B[1])
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def light_basis(l: np.ndarray) -> np.ndarray:
    """Rows: two unit axes orthogonal to ``l`` and ``l`` itself (3×3)."""
    l = np.asarray(l, dtype=np.float64) / np.linalg.norm(l)
    up = np.array([0.0, 1.0, 0.0]) if abs(l[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
    u = np.cross(up, l)
    u /= np.linalg.norm(u)
    return np.stack([u, np.cross(l, u), l])


# --------------------------------------------------------------------------- state


@dataclass(frozen=True)
class Lighting:
    """The lighting of one frame: ``Pa``, ``Pd`` ``(3,)`` (irradiance, the frame's unit), ``l``
    ``(3,)`` unit toward the sun, ``coeffs`` ``(P, 9, 3)`` the probes' SH9 radiance of the
    secondary light (:class:`ibl_dr.lighting.volume.IrradianceVolume`), ``sun`` whether the direct
    term and its shadows run (False: the sun is hidden or below the horizon); ``real_shadows``,
    ``virtual_shadows``: the two sets of shadows (real casters on virtual objects; virtual
    objects on the real scene and on themselves), each skipped when False (the effect planner,
    :mod:`ibl_dr.augment.planner`, decides)."""

    Pa: np.ndarray
    Pd: np.ndarray
    l: np.ndarray
    coeffs: np.ndarray
    sun: bool = True
    real_shadows: bool = True
    virtual_shadows: bool = True


@dataclass
class RenderResult:
    """One rendered frame: ``layer`` ``(H, W, 4)`` float32 (rgb: object radiance or darkening
    factor, α: coverage, see the module docstring), ``stencil`` ``(H, W)`` uint8 or None,
    ``ms`` per pass (GPU work is timed at the read-back).

    Supersampled (module docstring): ``premultiplied`` ``P`` and ``background_factor`` ``K``
    ``(H, W, 3)`` float32 hold the frame exactly (:meth:`composite`); ``layer`` then carries
    the mean coverage in α and, in rgb, ``P/α`` where α > ½ else ``K/(1 − α)`` (what
    :attr:`coverage` and :attr:`darkening` read); ``stencil`` is each pixel's first sample's."""

    layer: np.ndarray
    stencil: np.ndarray | None
    ms: dict = field(default_factory=dict)
    premultiplied: np.ndarray | None = None
    background_factor: np.ndarray | None = None

    def composite(self, background: np.ndarray) -> np.ndarray:
        """The augmented frame ``(H, W, 3)`` float32 over ``background`` ``(H, W, 3)``."""
        if self.premultiplied is None:
            return composite(self.layer, background)
        if background.shape != self.premultiplied.shape:
            raise ValueError(
                f"composite: background is {background.shape}, the render is "
                f"{self.premultiplied.shape}"
            )
        out = np.multiply(self.background_factor, background, dtype=np.float32)
        out += self.premultiplied
        return out

    @property
    def coverage(self) -> np.ndarray:
        """``(H, W)`` bool: virtual-object pixels."""
        return self.layer[..., 3] > 0.5

    @property
    def darkening(self) -> np.ndarray:
        """``(H, W, 3)``: the factor applied to the background (1 on objects and unshadowed)."""
        return np.where(self.coverage[..., None], 1.0, self.layer[..., :3])

    def shadow_on_real(self) -> np.ndarray:
        """``(H, W)`` bool: real-surface pixels darkened by a virtual object's shadow."""
        return ~self.coverage & np.any(self.layer[..., :3] < 1.0, axis=-1)

    def real_shadow_on_virtual(self) -> np.ndarray:
        """``(H, W)`` bool: virtual-object pixels in a real caster's shadow volume (stencil)."""
        if self.stencil is None:
            raise ValueError("rendered without keep_stencil=True")
        return self.coverage & ((self.stencil & _REAL_FLAG) != 0)


def _resolve(samples: np.ndarray, s: int) -> RenderResult:
    """A supersampled ``(s·H, s·W, 4)`` target averaged to camera pixels (module docstring)."""

    h, w = samples.shape[0] // s, samples.shape[1] // s
    P, K = np.empty((h, w, 3), np.float32), np.empty((h, w, 3), np.float32)
    layer = np.empty((h, w, 4), np.float32)
    resolve(samples, s, P, K, layer)
    return RenderResult(layer=layer, stencil=None, premultiplied=P, background_factor=K)


def composite(layer: np.ndarray, background: np.ndarray) -> np.ndarray:
    """``rgb · (α + (1 − α)·B)``: the augmented frame ``(H, W, 3)`` float32 from a rendered
    ``layer`` ``(H, W, 4)`` and the background ``B`` ``(H, W, 3)`` (linear radiance)."""
    if background.shape != (*layer.shape[:2], 3):
        raise ValueError(
            f"composite: background is {background.shape}, the render is {layer.shape[:2]} × 3"
        )
    a = layer[..., 3:4]
    out = np.subtract(1.0, background, dtype=np.float32)  # α + (1 − α)·B = B + α·(1 − B)
    out *= a
    out += background
    out *= layer[..., :3]
    return out


# --------------------------------------------------------------------------- GPU pieces


class _ProbeTextures:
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
        c = coeffs[self.src] * (A_HAT * _SH_C)[None, :, None]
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

    def bind(self, prog: G.ShaderProgram, first_unit: int) -> None:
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


class _VolumeBuffer:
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


class _ShadowMap:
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

    def render(self, prog: G.ShaderProgram, l: np.ndarray) -> None:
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


# --------------------------------------------------------------------------- renderer


def _image_texture(img: np.ndarray) -> int:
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


def _is_backdrop_plane(mesh, camera_pos: np.ndarray, region_pts: np.ndarray) -> bool:
    """A planar surface with the camera and the whole probe region on its front side casts no
    shadow anything visible could receive (the ground)."""
    v = np.asarray(mesh.vertices, dtype=np.float64)
    f = np.asarray(mesh.faces)
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    n = np.cross(b - a, c - a)
    n = n[np.linalg.norm(n, axis=1) > 0]
    if len(n) == 0:
        return False
    n0 = n[0] / np.linalg.norm(n[0])
    if np.max(np.abs((v - v[0]) @ n0)) > 1e-6 * (1 + np.ptp(v, axis=0).max()):
        return False
    side = np.concatenate([camera_pos[None], region_pts]) - v[0]
    return bool(np.all(side @ n0 > 0) or np.all(side @ n0 < 0))


class RealtimeRenderer:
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
    than :data:`FILL_THRESHOLD_DEG`), or None.
    ``supersample``: samples per side of a pixel (module docstring). ``sun_samples``: sun
    directions spread over the sun's disc (:data:`SUN_RADIUS_DEG`) for the virtual objects'
    shadows on the real scene, each with its own shadow volumes, the darkening averaged over
    them (penumbrae; 1: the hard shadow of the sun's centre, the paper's).
    ``darkening``: ``"normal"`` (needs ``sky_weight``, the camera G-buffer's ``c``
    ``(H, W, 3)``; without it ``c = 1``) or ``"paper"``. ``shadow_map_size``: texels per side of
    the fallback shadow maps. Needs an OpenGL context (:class:`~ibl_dr.core.gl.GLContext`;
    one is made and owned when ``context`` is None)."""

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
    ):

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
        self.scene, self.layout = scene, layout
        self.lookup, self.darkening = lookup, darkening
        self.width, self.height = scene.camera.resolution
        if self.width < 1 or self.height < 1:
            raise ValueError(f"RealtimeRenderer: camera resolution {scene.camera.resolution}")
        # real surfaces (phantom), virtual objects: checked before any GL object is made
        self.real = [(s.name, surface_mesh(s)) for s in scene.surfaces]
        self.virtual = [(v, virtual_mesh(v)) for v in scene.virtual_objects]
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
        self._own_ctx = context is None
        self.ctx = context or G.GLContext()
        self.ctx.make_current()
        cam = scene.camera
        self.clip_from_world = clip_from_camera(cam, near=near) @ np.linalg.inv(
            cam.world_from_camera
        )
        self.fbo = G.FloatFramebuffer(self.ss * self.width, self.ss * self.height)
        self.p_depth = G.ShaderProgram(_DEPTH_VS, _DEPTH_FS, name="depth")
        self.p_object = G.ShaderProgram(_OBJECT_VS, _OBJECT_FS, name="object")
        self.p_volume = G.ShaderProgram(_VOLUME_VS, _DEPTH_FS, name="shadow volume")
        self.p_quad = G.ShaderProgram(_QUAD_VS, _DEPTH_FS, name="stencil quad")
        self.p_darken = G.ShaderProgram(_DARKEN_VS, _DARKEN_FS, name="darkening")
        self.p_weight = G.ShaderProgram(_DARKEN_VS, _WEIGHT_FS, name="sun-sample weight")
        self.p_weight_sm = G.ShaderProgram(
            _DARKEN_VS, _WEIGHT_SM_FS, name="sun-sample weight (maps)"
        )
        self.quad_vao = int(G.GL.glGenVertexArrays(1))
        self.real_buf = [G.MeshBuffers.from_mesh(m) for _, m in self.real]
        self._vis = [np.asarray(v, np.float32) for v in self_visibility]
        self.self_sun_fill = self_sun_fill
        self._fill_l = None
        self.fill = [np.zeros((len(v), 3), np.float32) for v in self._vis]
        self.ambient_offset = [np.zeros((len(v), 3), np.float32) for v in self._vis]
        self.virtual_buf = [
            G.MeshBuffers.from_mesh(m, self._vertex_extra(k))
            for k, (_, m) in enumerate(self.virtual)
        ]
        self._check_region()
        # casters
        region_pts = np.array(
            [[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], dtype=np.float64
        )
        lo = layout.origin
        hi = layout.origin + (np.asarray(layout.shape) - 1) * layout.spacing
        region_pts = lo + region_pts * (hi - lo)
        eye = np.asarray(cam.world_from_camera)[:3, 3]
        self.casters: dict[str, list[Caster]] = {"real": [], "virtual": []}
        self.caster_log: list[str] = []
        sm_sets = {"real": [], "virtual": []}
        for kind, items in (
            ("real", self.real),
            ("virtual", [(v.name, m) for v, m in self.virtual]),
        ):
            for (name, mesh), buf in zip(
                items, self.real_buf if kind == "real" else self.virtual_buf, strict=True
            ):
                if kind == "real" and _is_backdrop_plane(mesh, eye, region_pts):
                    self.caster_log.append(f"{kind} {name}: backdrop plane, casts nothing visible")
                    continue
                c = prepare_caster(name, mesh)
                if c.closed:
                    self.casters[kind].append(c)
                    how = f"shadow volume ({c.repaired})" if c.repaired else "shadow volume"
                else:
                    sm_sets[kind].append((buf, c.vertices))
                    how = f"shadow map: {c.why}"
                self.caster_log.append(f"{kind} {name}: {how}")
        for line in self.caster_log:
            log.info("caster %s", line)
        self.volumes = {"real": _VolumeBuffer(), "virtual": _VolumeBuffer()}
        # per sun sample: (the real set's volumes, the virtual set's)
        self.soft_volumes = [
            (_VolumeBuffer(), _VolumeBuffer())
            for _ in range(self.sun_samples if self.sun_samples > 1 else 0)
        ]
        self.shadow_maps = {
            k: _ShadowMap(v, shadow_map_size) if v else None for k, v in sm_sets.items()
        }
        self.probes = _ProbeTextures(layout)
        # camera G-buffer sky weight for the normal-aware darkening (GL rows bottom-up)
        c = np.ones((self.height, self.width, 3), np.float32)
        if sky_weight is not None:
            if sky_weight.shape != (self.height, self.width, 3):
                raise ValueError(
                    f"sky_weight must be ({self.height}, {self.width}, 3), got {sky_weight.shape}"
                )
            c = np.asarray(sky_weight, np.float32)
        # the objects' sky occlusion (ibl_dr.lighting.occlusion), normal-aware darkening only
        self.occlusion = sky_occlusion is not None and darkening == "normal"
        ao = np.zeros((self.height, self.width, 3), np.float32)
        if sky_occlusion is not None:
            a = np.asarray(sky_occlusion, np.float32)
            if a.shape not in ((self.height, self.width), (self.height, self.width, 3)):
                raise ValueError(
                    f"sky_occlusion must be ({self.height}, {self.width}) or "
                    f"({self.height}, {self.width}, 3), got {a.shape}"
                )
            ao[:] = a[..., None] if a.ndim == 2 else a
        ys, xs = np.nonzero(np.any(ao != 0, axis=-1))
        # the occlusion passes touch only this window (GL rows bottom-up, framebuffer pixels):
        # x, y, w, h
        self.ao_box = (
            tuple(
                self.ss * v
                for v in (
                    int(xs.min()),
                    self.height - 1 - int(ys.max()),
                    int(np.ptp(xs)) + 1,
                    int(np.ptp(ys)) + 1,
                )
            )
            if len(ys)
            else None
        )
        self.occlusion = self.occlusion and self.ao_box is not None
        self.sky_occlusion = ao
        self.ao_tex = _image_texture(ao)
        self.c_tex = _image_texture(c)
        self.b_tex = _image_texture(np.zeros((self.height, self.width, 3), np.float32))
        self.f_tex = _image_texture(np.zeros((1, 1, 1), np.float32))
        if self.soft_volumes:  # the sun samples' f_r and f_v, at the framebuffer's size
            G.GL.glBindTexture(G.GL.GL_TEXTURE_2D, self.f_tex)
            G.GL.glTexImage2D(
                G.GL.GL_TEXTURE_2D, 0, G.GL.GL_RGBA32F, self.fbo.width, self.fbo.height, 0,
                G.GL.GL_RGBA, G.GL.GL_FLOAT, None,
            )  # fmt: skip
            G.GL.glBindTexture(G.GL.GL_TEXTURE_2D, 0)
        self._l = None
        self._soft_stale = True  # the sun samples' shares: rebuilt at the next soft darkening
        self._soft_box = None
        self._sets_on = {"real": True, "virtual": True}
        self._dummy_sm = _image_texture(np.ones((1, 1, 1), np.float32))

    # -- setup helpers
    def _vertex_extra(self, k: int) -> np.ndarray:
        """Object ``k``'s vertex attributes at locations 2–4: ``[F, 0, fill, 0, offset, 0]``
        ``(V, 12)``."""
        vis = self._vis[k]
        z = np.zeros((len(vis), 1), np.float32)
        parts = (vis, self.fill[k], self.ambient_offset[k])
        return np.concatenate([x for p in parts for x in (np.asarray(p, np.float32), z)], axis=1)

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
        l = np.asarray(l, np.float64) / np.linalg.norm(l)
        moved = self._fill_l is None or float(l @ self._fill_l) < np.cos(
            np.radians(FILL_THRESHOLD_DEG)
        )
        if self.self_sun_fill is not None and moved:
            self.fill = [np.asarray(f, np.float32).reshape(-1, 3) for f in self.self_sun_fill(l)]
            self.ctx.make_current()
            for k, buf in enumerate(self.virtual_buf):
                buf.update_extra(self._vertex_extra(k))
            self._fill_l = l.copy()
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
            parts = [shadow_volume(c, l) for c in self.casters[kind]]
            parts = [p for p in parts if len(p)]
            self.volumes[kind].upload(
                np.concatenate(parts) if parts else np.zeros((0, 4), np.float32)
            )
            sm = self.shadow_maps[kind]
            if sm is not None:
                self.p_depth.use()
                sm.render(self.p_depth, l)
        dirs = sun_disc_directions(l, self.sun_samples)
        for bufs, d in zip(self.soft_volumes, dirs, strict=False):
            for buf, kind in zip(bufs, ("real", "virtual"), strict=True):
                parts = [shadow_volume(c, d) for c in self.casters[kind]]
                parts = [p for p in parts if len(p)]
                buf.upload(np.concatenate(parts) if parts else np.zeros((0, 4), np.float32))
        self._l = l.copy()
        self._soft_stale = True

    # -- passes
    def _bind_shadow_maps(self, prog: G.ShaderProgram, unit: int, *, real: bool = True) -> None:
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

    def render(self, lighting: Lighting, *, keep_stencil: bool = False) -> RenderResult:
        """Render the virtual objects and their shadows for ``lighting``; returns the layer to
        composite (:func:`composite`)."""
        GL = G.GL
        t0 = time.perf_counter()
        self.ctx.make_current()
        Pa = np.asarray(lighting.Pa, np.float64).reshape(3)
        Pd = np.asarray(lighting.Pd, np.float64).reshape(3)
        l = np.asarray(lighting.l, np.float64).reshape(3)
        l = l / np.linalg.norm(l)
        sun = bool(lighting.sun) and l[1] > 0 and float(Pd.max()) > 0
        self._sets_on = {
            "real": bool(lighting.real_shadows),
            "virtual": bool(lighting.virtual_shadows),
        }
        ms = {}
        self.probes.upload(np.asarray(lighting.coeffs))
        if sun and (self._l is None or float(l @ self._l) < 1 - 1e-12):
            self._sun_moved(l)
        ms["setup"] = 1e3 * (time.perf_counter() - t0)
        fbo = self.fbo
        fbo.clear(color=(1.0, 1.0, 1.0, 0.0))
        GL.glEnable(GL.GL_DEPTH_TEST)
        GL.glDisable(GL.GL_CULL_FACE)
        GL.glDisable(GL.GL_BLEND)
        GL.glDisable(GL.GL_STENCIL_TEST)
        # 1. depth of the phantom real scene and the virtual objects
        GL.glColorMask(GL.GL_FALSE, GL.GL_FALSE, GL.GL_FALSE, GL.GL_FALSE)
        GL.glDepthMask(GL.GL_TRUE)
        GL.glDepthFunc(GL.GL_LESS)
        self.p_depth.use()
        self.p_depth.set_uniform("clip_from_world", self.clip_from_world)
        for b in self.real_buf + self.virtual_buf:
            b.draw()
        # 2. ambient of the virtual objects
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
        for (v, _), b in zip(self.virtual, self.virtual_buf, strict=True):
            po.set_uniform("albedo", np.asarray(v.albedo, np.float64))
            b.draw()
        if sun:
            # 3–4. shadow volumes: real set → flag bit 7; virtual set → count in bits 0–6
            GL.glColorMask(GL.GL_FALSE, GL.GL_FALSE, GL.GL_FALSE, GL.GL_FALSE)
            GL.glEnable(GL.GL_STENCIL_TEST)
            GL.glDepthFunc(GL.GL_LESS)
            GL.glEnable(GL.GL_DEPTH_CLAMP)
            # the real set also masks the virtual shadows and the occlusion (already shaded)
            if self._sets_on["real"] or self._sets_on["virtual"] or self.occlusion:
                self._draw_volumes("real", 0xFF)
                # in a real volume (count ≠ 0 in bits 0–6) → exactly the flag
                self._stencil_quad(GL.GL_LESS, _REAL_FLAG, _VIRTUAL_BITS, 0xFF)
            if self._sets_on["virtual"]:
                self._draw_volumes("virtual", _VIRTUAL_BITS)  # mod-128 count; bit 7 kept
            GL.glDisable(GL.GL_DEPTH_CLAMP)
            # 5. sun on the virtual objects outside every volume
            GL.glColorMask(GL.GL_TRUE, GL.GL_TRUE, GL.GL_TRUE, GL.GL_TRUE)
            GL.glStencilMask(0x00)
            # real_shadows off: the real flag (bit 7) does not shade the objects
            GL.glStencilFunc(GL.GL_EQUAL, 0, 0xFF if self._sets_on["real"] else _VIRTUAL_BITS)
            GL.glStencilOp(GL.GL_KEEP, GL.GL_KEEP, GL.GL_KEEP)
            GL.glDepthFunc(GL.GL_LEQUAL)
            GL.glEnable(GL.GL_BLEND)
            GL.glBlendFuncSeparate(GL.GL_ONE, GL.GL_ONE, GL.GL_ZERO, GL.GL_ONE)
            po.use()
            po.set_uniform("pass_kind", 1)
            po.set_uniform("ks", self.ks)
            if self.ks > 0:
                po.set_uniform("shininess", self.shininess)
                po.set_uniform("eye", np.asarray(self.scene.camera.world_from_camera)[:3, 3])
            for (v, _), b in zip(self.virtual, self.virtual_buf, strict=True):
                po.set_uniform("albedo", np.asarray(v.albedo, np.float64))
                b.draw()
            GL.glDisable(GL.GL_BLEND)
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
        GL.glFinish()
        ms["draw"] = 1e3 * (time.perf_counter() - t0) - ms["setup"]
        t1 = time.perf_counter()
        layer = fbo.read_rgba()
        stencil = fbo.read_stencil() if keep_stencil else None
        ms["readback"] = 1e3 * (time.perf_counter() - t1)
        if self.ss == 1:
            return RenderResult(layer=layer, stencil=stencil, ms=ms)
        t1 = time.perf_counter()
        res = _resolve(layer, self.ss)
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

    def _darken(self, Pa, Pd, l, *, sun: bool, soft: bool = False) -> None:
        """The background factors ``k`` on the real surfaces (module docstring, step 6): in the
        objects' sun shadow (stencil count ≠ 0 and not flagged; or stencil 0 and in a
        shadow-map caster's shadow) and, with the sky occlusion on, everywhere else near the
        objects (sunlit: stencil 0; real-shadowed: flagged; no sun: all). ``soft``: one pass
        over every real pixel from the sun samples' ``f_r``, ``f_v`` (:meth:`_darken_soft`)."""
        GL = G.GL
        pdk = self.p_darken
        pdk.use()
        pdk.set_uniform("clip_from_world", self.clip_from_world)
        pdk.set_uniform("mode", 0 if self.darkening == "normal" else 1)
        pdk.set_uniform("Pa", Pa)
        pdk.set_uniform("Pd", Pd if sun else np.zeros(3))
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
        self._stencil_quad(GL.GL_EQUAL, _REAL_FLAG, _REAL_FLAG, _VIRTUAL_BITS)
        GL.glColorMask(GL.GL_TRUE, GL.GL_TRUE, GL.GL_TRUE, GL.GL_FALSE)
        GL.glStencilMask(0x00)
        sm_virtual = self.shadow_maps["virtual"] is not None and self._sets_on["virtual"]
        if self._sets_on["virtual"]:
            GL.glStencilFunc(GL.GL_LESS, 0, _VIRTUAL_BITS)
            self._draw_darkening(state=0, shadow_map=False)
            if sm_virtual:  # shadow-map casters: stencil exactly 0, in the virtual map's shadow
                GL.glStencilFunc(GL.GL_EQUAL, 0, 0xFF)
                self._draw_darkening(state=0, shadow_map=True)
        if self.occlusion:
            self._occlusion_window(True)
            GL.glStencilFunc(GL.GL_EQUAL, 0, 0xFF)  # sunlit (shadow-map shadows excluded)
            self._draw_darkening(state=1, shadow_map=sm_virtual)
            GL.glStencilFunc(GL.GL_EQUAL, _REAL_FLAG, _REAL_FLAG)  # in real shadow
            self._draw_darkening(state=2, shadow_map=False)
            self._occlusion_window(False)
        GL.glColorMask(GL.GL_TRUE, GL.GL_TRUE, GL.GL_TRUE, GL.GL_TRUE)

    def _darken_soft(self, Pa, Pd, l) -> None:
        """Step 6 with sun samples: one darkening pass over the window of the sun samples'
        shares (:meth:`_soft_shares`, rebuilt when the sun has moved) and of the occlusion,
        ``k = 1 − a·a_share − f_v·d_share`` with ``B = c·Pa + b·Pd + f_r·Pd·max(n·l, 0)``: the
        mean of the samples' own ``k`` (every term but ``f_v``'s is the same for all samples),
        so a point in a real caster's penumbra loses to the objects only the sun the real
        scene leaves it."""
        if self._soft_stale:
            self._soft_shares()
            self._soft_stale = False
        boxes = [b for b in (self._soft_box, self.ao_box if self.occlusion else None) if b]
        if not boxes:
            return
        x0, y0 = min(b[0] for b in boxes), min(b[1] for b in boxes)
        x1 = max(b[0] + b[2] for b in boxes)
        y1 = max(b[1] + b[3] for b in boxes)
        G.GL.glEnable(G.GL.GL_SCISSOR_TEST)
        G.GL.glScissor(x0, y0, x1 - x0, y1 - y0)
        self._darken(Pa, Pd, l, sun=True, soft=True)
        G.GL.glDisable(G.GL.GL_SCISSOR_TEST)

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
            GL.glStencilFunc(GL.GL_EQUAL, 0, _VIRTUAL_BITS)  # outside this sample's volumes
            self._add_weight(pw, 1.0 / n, alpha)
            # in a real volume of this sample → exactly the flag
            self._stencil_quad(GL.GL_LESS, _REAL_FLAG, _VIRTUAL_BITS, 0xFF)
            GL.glDepthFunc(GL.GL_LESS)
            GL.glEnable(GL.GL_DEPTH_CLAMP)
            self._draw_volumes(virtual, _VIRTUAL_BITS)
            GL.glDisable(GL.GL_DEPTH_CLAMP)
            # the count cleared where flagged: count ≠ 0 is in the objects' shadow alone
            self._stencil_quad(GL.GL_EQUAL, _REAL_FLAG, _REAL_FLAG, _VIRTUAL_BITS)
            GL.glStencilFunc(GL.GL_LESS, 0, _VIRTUAL_BITS)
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

    def _add_weight(self, prog: G.ShaderProgram, weight: float, channels, *, blend=True) -> None:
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
        if on:
            G.GL.glEnable(G.GL.GL_SCISSOR_TEST)
            G.GL.glScissor(*self.ao_box)
        else:
            G.GL.glDisable(G.GL.GL_SCISSOR_TEST)

    def _draw_darkening(self, *, state: int, shadow_map: bool) -> None:
        pdk = self.p_darken
        pdk.use()
        pdk.set_uniform("state", state)
        pdk.set_uniform("use_shadow_map", 1 if shadow_map else 0)
        for b in self.real_buf:
            b.draw()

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
        for p in (self.p_depth, self.p_object, self.p_volume, self.p_quad, self.p_darken,
                  self.p_weight, self.p_weight_sm):  # fmt: skip
            p.delete()
        G.GL.glDeleteTextures(5, [self.c_tex, self._dummy_sm, self.ao_tex, self.b_tex, self.f_tex])
        G.GL.glDeleteVertexArrays(1, [self.quad_vao])
        self.fbo.delete()
        if self._own_ctx:
            self.ctx.close()

    def __enter__(self) -> RealtimeRenderer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
