"""The paper's normal env map (Jensen, Andersen & Madsen 2006), rendered by OpenGL.

The real-scene model is rendered from the capture point twice, white Lambertian surfaces, no
ambient, three directional lights of intensity 1 and no 1/π:

* pass 1: lights along **+X (red), +Y (green), +Z (blue)**, so channel k is ``max(n·e_k, 0)``;
* pass 2: lights along **−X (red), −Y (green), −Z (blue)**: channel k is ``max(−n·e_k, 0)``;

and ``n = pass1 − pass2`` (``max(x, 0) − max(−x, 0) = x``), normalised. Both passes go into a
float framebuffer (RGBA32F), so nothing is quantised to 8 bits.

Normals are the mesh's own (``TriangleMesh.normals``: flat per face for boxes and quads, smooth
on cylinder sides) interpolated across each triangle and normalised per fragment, and turned to
face the viewer (``n ← −n`` when ``n·(x − eye) > 0``): the convention of the ray-cast G-buffer
(:func:`ibl_dr.offline.transport.envmap_gbuffer`), where surfaces are two-sided.

The six 90° cube faces (default ``W/2`` texels square: ≤ 0.35° a texel) are rendered from the
capture position and resampled to our equirect layout (:mod:`ibl_dr.core.conventions`) by
**crease-guarded bilinear** interpolation: the 4 cube texels around a direction are blended only
where all 4 are covered and their normals agree within :data:`CREASE_DEG` (30°); elsewhere the
nearest texel is taken (``sampling="nearest"`` throughout; why and how much: docs/RENDER.md).
Sky/coverage always comes from the nearest texel.

Sky is where no fragment was drawn in either pass (alpha stays at the cleared 0; every fragment
writes alpha 1); its normal is 0.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ibl_dr.core import gl as G
from ibl_dr.core.conventions import check_equirect_shape, look_at, pixel_directions
from ibl_dr.core.gl_draw import MeshBuffers, ShaderProgram
from ibl_dr.core.glsl import shader_source
from ibl_dr.scene.spec import Scene, surface_mesh

#: Lights of the two passes: (unit direction toward the light, RGB colour), per channel.
PASS_POSITIVE = (np.eye(3), np.eye(3))
PASS_NEGATIVE = (-np.eye(3), np.eye(3))

#: Default near plane (m): geometry closer than this to the capture point is clipped.
NEAR_M = 0.01
#: Bilinear resampling blends 4 cube texels only if their normals agree within this (degrees).
CREASE_DEG = 30.0


#: Cube faces: view axis and up vector (world) of each 90° camera, in this order.
CUBE_FACES = (
    ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0)),
    ((-1.0, 0.0, 0.0), (0.0, 1.0, 0.0)),
    ((0.0, 1.0, 0.0), (0.0, 0.0, 1.0)),
    ((0.0, -1.0, 0.0), (0.0, 0.0, -1.0)),
    ((0.0, 0.0, 1.0), (0.0, 1.0, 0.0)),
    ((0.0, 0.0, -1.0), (0.0, 1.0, 0.0)),
)


@dataclass(frozen=True)
class NormalMap:
    """``normal`` ``(H, W, 3)`` float32, unit, facing the capture point, 0 on sky; ``sky``
    ``(H, W)`` bool; ``seconds``: wall time of the call (GL context creation included only when
    the call made its own); ``face_size``: cube face resolution used."""

    normal: np.ndarray
    sky: np.ndarray
    seconds: float
    face_size: int


def cube_face_rotations() -> np.ndarray:
    """``(6, 3, 3)`` world_from_camera rotations of the cube faces (OpenGL cameras looking down
    their −Z along :data:`CUBE_FACES`)."""
    return np.stack([look_at((0, 0, 0), axis, up)[:3, :3] for axis, up in CUBE_FACES])


def cube_coords(height: int, width: int, face_size: int):
    """Where every equirect texel direction falls on the cube: ``(face, row, col)``, ``face``
    ``(H, W)`` int64 (order :data:`CUBE_FACES`), ``row``/``col`` ``(H, W)`` float64 continuous
    texel coordinates with texel centres at integers (row 0 at the top of a face image as read by
    :meth:`~ibl_dr.core.gl.FloatFramebuffer.read_rgba`)."""
    d = pixel_directions(height, width)
    rot = cube_face_rotations()
    forward = -rot[:, :, 2]  # (6, 3)
    face = np.argmax(d @ forward.T, axis=-1)
    dc = np.einsum("hwji,hwj->hwi", rot[face], d)  # camera coordinates (R^T d)
    depth = -dc[..., 2]  # ≥ 1/√3 on the chosen face
    x, y = dc[..., 0] / depth, dc[..., 1] / depth  # NDC in [-1, 1]
    s = face_size
    return face, (1 - y) / 2 * s - 0.5, (x + 1) / 2 * s - 0.5


def _nearest(face_size, row, col):
    s = face_size
    r = np.clip(np.floor(row + 0.5), 0, s - 1).astype(np.int64)
    c = np.clip(np.floor(col + 0.5), 0, s - 1).astype(np.int64)
    return r, c


def _bilinear_taps(face_size, row, col):
    """The 4 texels around each point (clamped to the face) and their weights: lists of
    ``(r, c, w)`` with arrays of the points' shape."""
    s = face_size
    r0, c0 = np.floor(row), np.floor(col)
    tr, tc = row - r0, col - c0
    taps = []
    for dr, wr in ((0, 1 - tr), (1, tr)):
        for dc, wc in ((0, 1 - tc), (1, tc)):
            r = np.clip(r0 + dr, 0, s - 1).astype(np.int64)
            c = np.clip(c0 + dc, 0, s - 1).astype(np.int64)
            taps.append((r, c, wr * wc))
    return taps


def cube_to_equirect(
    faces: np.ndarray, height: int, width: int, *, sampling: str = "nearest"
) -> np.ndarray:
    """Resample cube faces ``(6, S, S, C)`` (order :data:`CUBE_FACES`) to an ``(H, W, C)``
    equirect map, by ``"nearest"`` texel or ``"bilinear"`` within a face (clamped at its
    border)."""
    faces = np.asarray(faces)
    if faces.ndim != 4 or faces.shape[0] != 6 or faces.shape[1] != faces.shape[2]:
        raise ValueError(f"cube faces: expected (6, S, S, C), got {faces.shape}")
    s = faces.shape[1]
    f, row, col = cube_coords(height, width, s)
    if sampling == "nearest":
        r, c = _nearest(s, row, col)
        return faces[f, r, c]
    if sampling == "bilinear":
        return sum(w[..., None] * faces[f, r, c] for r, c, w in _bilinear_taps(s, row, col))
    raise ValueError(f"sampling must be 'nearest' or 'bilinear', got {sampling!r}")


def resample_normals(
    normals: np.ndarray,
    covered: np.ndarray,
    height: int,
    width: int,
    *,
    sampling: str = "bilinear",
    crease_deg: float = CREASE_DEG,
) -> tuple[np.ndarray, np.ndarray]:
    """Cube-face normals ``(6, S, S, 3)`` and coverage ``(6, S, S)`` bool to an equirect
    ``(normal (H, W, 3) float64 unit or 0, sky (H, W) bool)``.

    Coverage (hence sky) always comes from the nearest texel. ``"bilinear"`` interpolates the
    normal only where all 4 taps are covered and every pair of them agrees within
    ``crease_deg``; elsewhere (silhouettes, creases between faces) it takes the nearest texel,
    so a normal is never an average across an edge. ``"nearest"`` takes the nearest always."""
    normals = np.asarray(normals, dtype=np.float64)
    covered = np.asarray(covered, dtype=bool)
    s = normals.shape[1]
    f, row, col = cube_coords(height, width, s)
    r, c = _nearest(s, row, col)
    n = normals[f, r, c]
    sky = ~covered[f, r, c]
    if sampling == "bilinear":
        taps = _bilinear_taps(s, row, col)
        vals = [normals[f, tr, tc] for tr, tc, _ in taps]
        smooth = np.all([covered[f, tr, tc] for tr, tc, _ in taps], axis=0)
        unit = [v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-30) for v in vals]
        cos_min = np.cos(np.radians(crease_deg))
        for i in range(4):
            for j in range(i + 1, 4):
                smooth &= np.sum(unit[i] * unit[j], axis=-1) >= cos_min
        lerp = sum(w[..., None] * v for (_, _, w), v in zip(taps, vals, strict=True))
        n = np.where(smooth[..., None], lerp, n)
    elif sampling != "nearest":
        raise ValueError(f"sampling must be 'nearest' or 'bilinear', got {sampling!r}")
    norm = np.linalg.norm(n, axis=-1, keepdims=True)
    bad = sky[..., None] | (norm == 0)
    n = np.where(bad, 0.0, n / np.where(norm == 0, 1.0, norm))
    return n, sky


def render_cube(fbo: G.FloatFramebuffer, eye, near: float, far: float, draw) -> np.ndarray:
    """Render the six 90° faces around ``eye`` into ``fbo`` (square) and read them back:
    ``(6, S, S, 4)`` float32. ``draw(clip_from_world, world_from_camera)`` issues the draw calls
    of one face after the framebuffer was cleared to 0 (depth 1)."""
    if fbo.width != fbo.height:
        raise ValueError(f"render_cube: framebuffer must be square, got {fbo.width}×{fbo.height}")
    proj = G.perspective(90.0, 1.0, near, far)
    eye = np.asarray(eye, dtype=np.float64)
    out = np.empty((6, fbo.height, fbo.width, 4), np.float32)
    for k, (axis, up) in enumerate(CUBE_FACES):
        world_from_camera = look_at(eye, eye + np.asarray(axis), up)
        camera_from_world = np.linalg.inv(world_from_camera)
        fbo.clear((0.0, 0.0, 0.0, 0.0))
        draw(proj @ camera_from_world, world_from_camera)
        out[k] = fbo.read_rgba()
    return out


def _scene_meshes(scene: Scene):
    return [surface_mesh(s) for s in scene.surfaces]


def two_pass_normal_envmap(
    scene: Scene,
    height: int,
    width: int,
    *,
    face_size: int | None = None,
    context: G.GLContext | None = None,
    near: float = NEAR_M,
    sampling: str = "bilinear",
    crease_deg: float = CREASE_DEG,
) -> NormalMap:
    """The paper's normal env map of ``scene``'s real surfaces at the capture position.

    ``face_size``: cube face resolution, default ``width // 2`` (a cube texel spans ≤ 0.35° at
    512 wide, vs 0.70° per equirect column at the equator); at least ``width // 4`` is sensible.
    ``sampling``/``crease_deg``: cube-to-equirect resampling (:func:`resample_normals`).
    ``context``: a :class:`~ibl_dr.core.gl.GLContext` to use (made current); without one a
    context is made and closed here. ``near``: near plane in metres (far: beyond the farthest
    vertex)."""
    t0 = time.perf_counter()
    check_equirect_shape(height, width, name="normal env map")
    face_size = max(width // 2, 16) if face_size is None else int(face_size)
    if face_size < 1:
        raise ValueError(f"face_size must be ≥ 1, got {face_size}")
    own = context is None
    ctx = G.GLContext() if own else context
    try:
        ctx.make_current()
        eye = np.asarray(scene.capture.position_m, dtype=np.float64)
        meshes = _scene_meshes(scene)
        far = 1.05 * max(float(np.linalg.norm(m.vertices - eye, axis=1).max()) for m in meshes)
        far = max(far, 2 * near)
        faces = _render_two_passes(meshes, eye, near, far, face_size)
    finally:
        if own:
            ctx.close()
    pos, neg = faces
    covered = (pos[..., 3] > 0) | (neg[..., 3] > 0)  # sky: no fragment in either pass
    n, sky = resample_normals(
        pos[..., :3] - neg[..., :3],
        covered,
        height,
        width,
        sampling=sampling,
        crease_deg=crease_deg,
    )
    return NormalMap(
        normal=n.astype(np.float32),
        sky=sky,
        seconds=time.perf_counter() - t0,
        face_size=face_size,
    )


def _render_two_passes(meshes, eye, near, far, face_size):
    """Both passes' cube faces, ``((6, S, S, 4), (6, S, S, 4))``, in the current context."""
    GL = G.GL
    program = ShaderProgram(
        shader_source("world.vert.glsl", "ibl_dr.core"),
        shader_source("normals.frag.glsl", "ibl_dr.offline"),
        name="normal env map",
    )
    buffers = [MeshBuffers.from_mesh(m) for m in meshes]
    fbo = G.FloatFramebuffer(face_size, face_size)
    try:
        GL.glEnable(GL.GL_DEPTH_TEST)
        GL.glDepthFunc(GL.GL_LESS)
        GL.glDisable(GL.GL_CULL_FACE)  # two-sided surfaces
        GL.glDisable(GL.GL_BLEND)
        GL.glDisable(GL.GL_STENCIL_TEST)
        program.use()
        program.set_uniform("eye", eye)
        results = []
        for dirs, colors in (PASS_POSITIVE, PASS_NEGATIVE):
            program.set_uniform("light_dir", dirs)
            program.set_uniform("light_color", colors)

            def draw(clip_from_world, _world_from_camera):
                program.set_uniform("clip_from_world", clip_from_world)
                for b in buffers:
                    b.draw()

            results.append(render_cube(fbo, eye, near, far, draw))
        GL.glFinish()
        return tuple(results)
    finally:
        fbo.delete()
        for b in buffers:
            b.delete()
        program.delete()
        GL.glUseProgram(0)
