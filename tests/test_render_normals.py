"""The GL layer (float framebuffer, shaders, clear errors) and the paper's two-pass normal env
map against Mitsuba's ray-cast G-buffer on both embedded scenes.

Edges (excluded from the angular comparison): the ray-cast G-buffer is labelled per texel by its
surface id, sky = −1. A texel is *non-edge* when all 8 neighbours carry its label — rows clamped
at the poles (row 0 / H − 1 are their own neighbours above / below), columns wrapping around in
longitude. Sky texels have no normal and are then dropped, so the compared set is "non-edge and
not sky". Creases *inside* one surface (two faces of a box) are not edges by this definition and
stay in the comparison.
"""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ibl_dr.core.conventions import pixel_directions
from ibl_dr.core.gl import GL, MIN_GL_VERSION, FloatFramebuffer, GLContext, _gl_version
from ibl_dr.core.gl_draw import ShaderError, ShaderProgram
from ibl_dr.offline.normals import two_pass_normal_envmap
from ibl_dr.offline.transport import envmap_gbuffer, non_edge_mask
from ibl_dr.scene.spec import load_scene

ROOT = Path(__file__).resolve().parents[1]
SCENES = ["courtyard", "parking"]
H, W = 256, 512  # the captures' resolution (scene.toml: resolution = [512, 256])


@pytest.fixture(scope="module")
def ctx():

    with GLContext() as c:
        yield c


def _run(code: str, **env) -> subprocess.CompletedProcess:
    e = {k: v for k, v in os.environ.items() if k not in ("PYOPENGL_PLATFORM", "DISPLAY")}
    e.update(env)
    return subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=e, timeout=120, cwd=ROOT
    )


def angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle between vectors (float64 atan2: no arccos round-off near 0)."""
    a, b = a.astype(np.float64), b.astype(np.float64)
    return np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), np.sum(a * b, axis=-1)))


def test_non_edge_mask_definition():
    lab = np.zeros((6, 12), dtype=np.int32)
    lab[2, 5] = 1
    lab[:, 0] = 2  # column 0 differs: columns 11 (wrapped) and 1 are edges too
    m = non_edge_mask(lab)
    assert not m[1:4, 4:7].any() and m[0, 8] and m[5, 8]  # rows clamped at the poles
    assert not m[:, [11, 0, 1]].any() and m[:, 2].all() and m[:, 10].all()  # columns wrap
    assert m[4, 5] and m[0, 5] and m.sum() == 6 * 12 - 9 - 6 * 3


# --------------------------------------------------------------------------- GL layer


@pytest.mark.gl
def test_float_framebuffer_reads_back_unquantised_floats(ctx):

    with FloatFramebuffer(7, 5) as fb:
        fb.clear((123.5, -2.25, 1e-7, 0.5), depth=0.25, stencil=7)
        rgba, rgb = fb.read_rgba(), fb.read_color()
        assert rgb.shape == (5, 7, 3) and rgb.dtype == np.float32
        assert np.array_equal(
            rgba, np.broadcast_to(np.float32([123.5, -2.25, 1e-7, 0.5]), rgba.shape)
        )
        assert np.array_equal(rgb, rgba[..., :3])
        assert np.all(np.abs(fb.read_depth() - 0.25) <= 2.0**-23)  # 24-bit unorm depth
        assert np.all(fb.read_stencil() == 7)  # there is a stencil buffer
        # Row 0 is the top: clear only GL's top 2 rows (y = 3, 4) to another value.
        GL.glEnable(GL.GL_SCISSOR_TEST)
        GL.glScissor(0, 3, 7, 2)
        GL.glClearColor(1000.25, 0, 0, 1)
        GL.glClear(GL.GL_COLOR_BUFFER_BIT)
        GL.glDisable(GL.GL_SCISSOR_TEST)
        top = fb.read_color()[..., 0]
        assert np.all(top[:2] == 1000.25) and np.all(top[2:] == 123.5)
    assert fb.fbo is None


@pytest.mark.gl
def test_shader_errors_are_readable(ctx):

    vs = (
        "#version 330 core\nlayout(location = 0) in vec3 p;\n"
        "void main() { gl_Position = vec4(p, 1); }\n"
    )
    bad = "#version 330 core\nout vec4 c;\nvoid main() {\n  c = vec4(1) * not_declared;\n}\n"
    with pytest.raises(ShaderError, match=r"fragment shader failed[\s\S]*not_declared"):
        ShaderProgram(vs, bad, name="t")
    good = (
        "#version 330 core\nuniform vec3 tint;\nout vec4 c;\nvoid main() { c = vec4(tint, 1); }\n"
    )
    prog = ShaderProgram(vs, good, name="t")
    prog.set_uniform("tint", [1.0, 2.0, 3.0])
    with pytest.raises(KeyError, match="active: tint"):
        prog.set_uniform("tnit", [1.0, 2.0, 3.0])
    prog.delete()


@pytest.mark.gl
def test_bogus_gl_platform_gives_a_clear_error():
    r = _run(
        "from ibl_dr.core.gl import GLContext\nGLContext()", PYOPENGL_PLATFORM="no_such_platform"
    )
    assert r.returncode != 0
    assert "BackendError" in r.stderr and "no_such_platform" in r.stderr, r.stderr
    assert "libegl1 libegl-mesa0 libgl1-mesa-dri" in r.stderr, r.stderr


@pytest.mark.gl
def test_missing_libegl_gives_a_clear_error():
    # Simulate a machine without libEGL: PyOpenGL's library loader fails for "EGL".
    code = (
        "import OpenGL.platform.ctypesloader as cl\n"
        "orig = cl._loadLibraryPosix\n"
        "def fake(t, name, mode):\n"
        "    if name == 'EGL':\n"
        "        raise OSError('simulated: libEGL.so.1 not found')\n"
        "    return orig(t, name, mode)\n"
        "cl._loadLibraryPosix = fake\n"
        "from ibl_dr.core.gl import GLContext\n"
        "GLContext()\n"
    )
    r = _run(code, PYOPENGL_PLATFORM="egl")
    assert r.returncode != 0
    last = r.stderr.strip().splitlines()[-1]
    assert last.startswith("ibl_dr.core.backend.BackendError"), r.stderr
    # PyOpenGL's own wording changes between releases (3.1: "Unable to load EGL library",
    # 4.0: "found no EGL library"); ours names the platform, the cause and the fix
    assert "via egl" in last and "EGL library" in last, last
    assert "libegl1 libegl-mesa0" in last, last


@pytest.mark.gl
def test_contexts_do_not_terminate_each_other(ctx):

    fb = FloatFramebuffer(2, 2)
    with GLContext() as other:
        assert _gl_version(other.version) >= MIN_GL_VERSION
    ctx.make_current()  # pyrender's own delete_context would have terminated the shared display
    fb.clear(3.0)
    assert np.all(fb.read_color() == 3.0)
    fb.delete()
    assert GL.glGetString(GL.GL_VERSION)


# --------------------------------------------------------------------------- normal env map


@pytest.mark.gl
@pytest.mark.mitsuba
@pytest.mark.parametrize("name", SCENES)
def test_two_pass_normals_match_ray_cast_gbuffer(ctx, name):

    scene = load_scene(ROOT / "scenes" / name)
    g = envmap_gbuffer(scene, height=H, width=W)
    nm = two_pass_normal_envmap(scene, H, W, context=ctx)
    assert nm.normal.shape == (H, W, 3) and nm.normal.dtype == np.float32
    assert nm.sky.shape == (H, W) and nm.face_size >= W // 4

    keep = non_edge_mask(np.where(g.sky, -1, g.surface_id))
    assert np.array_equal(nm.sky[keep], g.sky[keep]), "sky differs away from edges"
    assert np.all(nm.normal[nm.sky] == 0)
    lengths = np.linalg.norm(nm.normal[~nm.sky], axis=-1)
    assert np.allclose(lengths, 1.0, atol=1e-5)

    cmp = keep & ~g.sky
    err = angle_deg(nm.normal, g.normal)[cmp]
    frac = cmp.mean()
    print(
        f"\n{name}: mean angular error {err.mean():.4f}° over {cmp.sum()} non-edge surface "
        f"texels ({100 * frac:.1f}% of {H}×{W}); p99 {np.percentile(err, 99):.4f}°, "
        f"{(err > 1).sum()} texels > 1°; {nm.seconds * 1e3:.0f} ms, face {nm.face_size}"
    )
    assert frac > 0.4, f"only {100 * frac:.1f}% of texels compared"
    assert err.mean() <= 1.0, f"mean angular error {err.mean():.3f}° > 1°"
    assert np.percentile(err, 99) <= 0.5
    # Facing the viewer: n · (direction from the capture point) < 0 on every surface texel.

    facing = np.sum(nm.normal * pixel_directions(H, W), axis=-1)
    assert np.all(facing[~nm.sky] <= 1e-6)
    assert nm.seconds < 5.0
