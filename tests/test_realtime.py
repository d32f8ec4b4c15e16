"""The real-time renderer: shadow-volume geometry, and the rendered frame against Mitsuba.

The Mitsuba reference (:mod:`ibl_dr.render.mitsuba_check`) ray-traces the renderer's lighting
model at the pixel centres without Monte Carlo noise, so the tolerances are those of the
rasteriser: float32 shading (≪ 0.1 %), per-vertex interpolation of a smooth probe field, and a
handful of pixels at shadow boundaries (the shadow terminator on smooth-shaded meshes, which
the separate IoU figures bound).
"""

from __future__ import annotations

import dataclasses
import fnmatch
import logging
import tomllib
import types
from pathlib import Path

import numpy as np
import pytest

from ibl_dr.cli.main import main
from ibl_dr.core.conventions import SUN_RADIUS_DEG
from ibl_dr.core.envmap import SH9_C, sh9_basis, sh9_irradiance
from ibl_dr.core.exr import read_exr, write_exr
from ibl_dr.core.geometry import TriangleMesh, box
from ibl_dr.core.glsl import shader_names, shader_source
from ibl_dr.lighting import volume as V
from ibl_dr.lighting.occlusion import (
    multi_bounce,
    object_self_occlusion,
    object_self_visibility,
    object_sky_occlusion,
)
from ibl_dr.lighting.volume import interpolate
from ibl_dr.mitsuba import build as MS
from ibl_dr.mitsuba import wrappers as R
from ibl_dr.offline import transport as O
from ibl_dr.offline.transport import camera_rays, non_edge_mask
from ibl_dr.render.composite import REAL_FLAG, composite, resolve_supersampled
from ibl_dr.render.frame import Lighting, sun_disc_directions
from ibl_dr.render.mitsuba_check import iou, reference_layer
from ibl_dr.render.realtime import FILL_THRESHOLD_DEG, RealtimeRenderer
from ibl_dr.render.shadow_volume import finite_volume_mesh, prepare_caster
from ibl_dr.scene.spec import Pose, load_scene, virtual_mesh
from ibl_dr.scene.sun import direction_from_angles, sun_position

ROOT = Path(__file__).resolve().parents[1]

#: (scene, local time): a real caster's shadow edge crosses the virtual object, and the object's
#: shadow falls on sunlit ground (courtyard: shadow volumes; parking: suzanne is not closed and
#: casts through a shadow map).
CASES = [("courtyard", "2026-06-21T17:30:00"), ("parking", "2026-10-15T15:30:00")]


# --------------------------------------------------------------------------- geometry (no GL)


def _winding_number(mesh, points: np.ndarray) -> np.ndarray:
    """Generalised winding number of a closed mesh at ``points`` (1 inside an outward-wound
    surface, 0 outside): the triangles' solid angles (Van Oosterom & Strackee 1983) over 4π."""
    t = mesh.triangles[None] - points[:, None, None, :]  # (N, F, 3, 3)
    a, b, c = t[:, :, 0], t[:, :, 1], t[:, :, 2]
    la, lb, lc = (np.linalg.norm(x, axis=-1) for x in (a, b, c))
    num = np.einsum("nfk,nfk->nf", a, np.cross(b, c))
    den = la * lb * lc + np.einsum("nfk,nfk->nf", a, b) * lc
    den += np.einsum("nfk,nfk->nf", b, c) * la + np.einsum("nfk,nfk->nf", c, a) * lb
    return 2 * np.arctan2(num, den).sum(axis=1) / (4 * np.pi)


def test_box_volume_is_closed_and_outward():

    c = prepare_caster("box", box((0, 1, 0), (2, 2, 1), bottom=False))
    assert c.closed and "closed holes" in c.repaired
    for l in ([0.3, 0.9, 0.2], [0.0, 1.0, 0.0], [-0.7, 0.2, 0.5]):
        m = finite_volume_mesh(c, np.array(l), 100.0)
        assert m.is_watertight and m.is_winding_consistent
        assert m.volume > 0  # wound outward: the depth-fail count's sign convention


def test_bunny_volume_contains_its_shadow_and_suzanne_is_flagged():

    bunny = load_scene(ROOT / "scenes" / "courtyard").virtual_objects[0]
    c = prepare_caster("bunny", virtual_mesh(bunny))
    assert c.closed
    l = np.array([0.4, 0.8, 0.3]) / np.linalg.norm([0.4, 0.8, 0.3])
    m = finite_volume_mesh(c, l, 20.0)
    # points swept from the bunny's centre away from the sun are inside; toward it, outside
    centre = c.vertices.mean(axis=0)
    inside = centre - np.outer([0.5, 2.0, 10.0], l)
    outside = centre + np.outer([0.5, 2.0], l)
    assert np.all(_winding_number(m, inside) > 0.5)
    assert np.all(np.abs(_winding_number(m, outside)) < 0.5)
    suzi = load_scene(ROOT / "scenes" / "parking").virtual_objects[0]
    s = prepare_caster("suzanne", virtual_mesh(suzi))
    assert not s.closed and "boundary edges" in s.why
    with pytest.raises(ValueError, match="not closed"):
        finite_volume_mesh(s, l, 1.0)


def test_screen_window_holds_the_hull_in_front_of_the_camera():
    """:func:`~ibl_dr.render.frame.screen_window` holds every point of the points' convex hull
    that lies in front of ``w_min`` (random convex combinations, some of the points behind the
    camera), and is none larger than the front points' own box where all are in front; the
    shadow hull holds every box point a hull point shadows."""
    from ibl_dr.render.frame import box_corners, screen_window, shadow_hull

    rng = np.random.default_rng(5)
    P = np.array([[1.2, 0, 0, 0], [0, 1.6, 0, 0], [0, 0, -1, -0.1], [0, 0, -1, 0]], float)
    size = (640, 480)
    for _ in range(20):
        pts = rng.normal([0, 0, -3], [2, 2, 3], (12, 3))
        box = screen_window(pts, P, size, 0.05)
        q = rng.dirichlet(np.ones(len(pts)), 20000) @ np.c_[pts, np.ones(len(pts))] @ P.T
        q = q[q[:, 3] >= 0.05]
        px = (q[:, :2] / q[:, 3:] + 1) / 2 * size
        px = px[(px >= 0).all(axis=1) & (px < size).all(axis=1)]
        if box is None:
            assert not len(px)
            continue
        x, y, w, h = box
        assert np.all((px[:, 0] >= x) & (px[:, 0] <= x + w) & (px[:, 1] >= y) & (px[:, 1] <= y + h))
    front = rng.normal([0, 0, -5], [1, 1, 0.5], (12, 3))
    x, y, w, h = screen_window(front, P, size, 0.05)
    q = np.c_[front, np.ones(12)] @ P.T
    px = (q[:, :2] / q[:, 3:] + 1) / 2 * size
    assert x >= np.floor(px[:, 0].min()) - 1 and x + w <= np.ceil(px[:, 0].max()) + 1
    lo, hi = np.array([-5.0, 0, -5]), np.array([5.0, 4, 5])
    corners = box_corners(rng.uniform([-1, 0.5, -1], [1, 2, 1], (20, 3)))
    l = np.array([0.4, 0.5, -0.3])
    hull = shadow_hull(corners, l, lo, hi)
    from scipy.spatial import Delaunay

    inside = Delaunay(hull)
    p = rng.dirichlet(np.ones(8), 2000) @ corners
    for t in np.linspace(0, 20, 41):
        s = p - t * l / np.linalg.norm(l)
        keep = np.all((s >= lo) & (s <= hi), axis=1)
        assert np.all(inside.find_simplex(s[keep], tol=1e-9) >= 0)


# --------------------------------------------------------------------------- rendering


def _smooth_coeffs(layout, seed: int = 0) -> np.ndarray:
    """A smooth, positive SH9 field over the probes: a sky-like L00/L1 plus gentle gradients."""
    rng = np.random.default_rng(seed)
    P = layout.n_probes
    x = (layout.positions - layout.positions.mean(axis=0)) / 4.0
    c = np.zeros((P, 9, 3))
    c[:, 0] = np.array([0.9, 1.0, 1.2]) * (1.0 + 0.3 * x[:, [0]] - 0.2 * x[:, [2]])
    c[:, 1] = np.array([0.3, 0.35, 0.45]) * (1.0 + 0.2 * x[:, [1]])
    c[:, 2:] = 0.03 * rng.standard_normal((1, 7, 3))
    return c


@pytest.fixture(scope="module")
def setups():
    """Per scene: (scene, layout, smooth probe coefficients, camera sky weight c)."""

    out = {}
    for name, _ in CASES:
        scene = load_scene(ROOT / "scenes" / name)
        W, H = 256, 128
        ms = O.real_scene(scene)
        g = O.envmap_gbuffer(scene, height=H, width=W, mscene=ms)
        _, far = O.footprint_distance_range(scene, height=H, width=W, mscene=ms)
        lay = V.probe_layout(scene, g.surface_id, far, mscene=ms, M=64)
        w, h = scene.camera.resolution
        c = np.random.default_rng(1).uniform(0.3, 1.0, (h, w, 3))
        out[name] = (scene, lay, _smooth_coeffs(lay), c)
    return out


def _lighting(scene, when, coeffs, **kw):

    l = sun_position(scene.site, when).direction
    return Lighting(
        Pa=np.array([0.15, 0.24, 0.42]), Pd=np.array([1.48, 1.23, 0.93]), l=l, coeffs=coeffs, **kw
    )


def _interior(labels):

    ok = non_edge_mask(labels)
    ok[:, [0, -1]] = ok[[0, -1], :] = False
    return ok


@pytest.mark.gl
@pytest.mark.mitsuba
@pytest.mark.parametrize("name,when", CASES)
@pytest.mark.parametrize("lookup", ["pixel", "vertex"])
def test_render_matches_mitsuba(setups, name, when, lookup):

    scene, lay, coeffs, c = setups[name]
    lit = _lighting(scene, when, coeffs)
    ref = reference_layer(scene, lay, lit, sky_weight=c)
    with RealtimeRenderer(scene, lay, lookup=lookup, sky_weight=c) as r:
        res = r.render(lit, keep_stencil=True)
        amb = r.render(dataclasses.replace(lit, sun=False))
    # shading on diffuse pixels lit in both (the shadow masks are compared below)
    gl_lit = np.any(res.layer[..., :3] > amb.layer[..., :3] * (1 + 1e-4), axis=-1)
    m = ref.lit & gl_lit & res.coverage & _interior(ref.labels)
    assert m.sum() > 50
    rel = np.abs(res.layer[..., :3][m] - ref.layer[..., :3][m]) / ref.layer[..., :3][m]
    assert rel.mean() <= 0.01, f"{lookup}: mean relative error {rel.mean():.4%}"
    # the paper's two shadow sets, both non-empty in these cases
    assert ref.shadow_on_real.sum() > 100 and ref.real_on_virtual.sum() > 100
    assert iou(res.shadow_on_real(), ref.shadow_on_real) >= 0.98
    assert iou(res.real_shadow_on_virtual(), ref.real_on_virtual) >= 0.98
    # virtual objects self-shadow: lit pixels agree with Mitsuba's shadow rays
    both = res.coverage & ref.virtual & _interior(ref.labels)
    assert iou(gl_lit & both, ref.lit & both) >= 0.95
    # the darkening factor where both darken: the normal-aware ratio of the G-buffer's c
    k = res.shadow_on_real() & ref.shadow_on_real
    np.testing.assert_allclose(res.layer[..., :3][k], ref.layer[..., :3][k], rtol=1e-5)


@pytest.mark.gl
@pytest.mark.mitsuba
def test_paper_and_normal_darkening_differ_as_the_model_says(setups):
    """The paper's ratio is one constant ``Pa/(Pa + Pd)``; the normal-aware one varies with
    ``c`` and ``n·l`` and is larger where the surface meets the sun at a slant."""

    scene, lay, coeffs, c = setups["courtyard"]
    lit = _lighting(scene, CASES[0][1], coeffs)
    with RealtimeRenderer(scene, lay, darkening="paper", sky_weight=c) as r:
        paper = r.render(lit)
    with RealtimeRenderer(scene, lay, darkening="normal", sky_weight=c) as r:
        normal = r.render(lit)
    ref = reference_layer(scene, lay, lit, darkening="paper", sky_weight=c)
    k = paper.shadow_on_real() & normal.shadow_on_real()
    assert k.sum() > 100
    want = np.broadcast_to(lit.Pa / (lit.Pa + lit.Pd), (int(k.sum()), 3))
    np.testing.assert_allclose(paper.layer[..., :3][k], want, rtol=1e-6)
    np.testing.assert_allclose(ref.layer[..., :3][k], want, rtol=1e-12)
    kn = normal.layer[..., :3][k]
    assert np.ptp(kn, axis=0).min() > 0.01  # varies over the shadow
    assert np.abs(kn - want).mean() > 0.01


@pytest.mark.gl
def test_sun_below_horizon_and_hidden_sun_skip_direct_and_shadows(setups):

    scene, lay, coeffs, _ = setups["courtyard"]
    lit = _lighting(scene, CASES[0][1], coeffs)
    with RealtimeRenderer(scene, lay) as r:
        hidden = r.render(dataclasses.replace(lit, sun=False), keep_stencil=True)
        below = r.render(dataclasses.replace(lit, l=lit.l * np.array([1, -1, 1])))
    for res in (hidden, below):
        assert not res.shadow_on_real().any()
        assert np.all(np.isfinite(res.layer)) and np.all(res.layer[res.coverage][:, :3] > 0)
    np.testing.assert_array_equal(hidden.layer, below.layer)
    assert not hidden.stencil.any()


@pytest.mark.gl
def test_gpu_probe_lookup_equals_the_cpu_interpolation(setups):
    """Per-pixel GPU irradiance (sun off, albedo π → the layer is E) vs
    ``IrradianceVolume.irradiance`` at the same points; also outside the region: clamped with a
    warning, not black."""

    scene, lay, coeffs, _ = setups["parking"]
    v = scene.virtual_objects[0]
    moved = dataclasses.replace(
        scene, virtual_objects=[dataclasses.replace(v, albedo=(np.pi, np.pi, np.pi))]
    )
    lit = dataclasses.replace(_lighting(scene, CASES[1][1], coeffs), sun=False)
    with RealtimeRenderer(moved, lay, lookup="pixel") as r:
        res = r.render(lit)
    ms = MS.build(scene, include_virtual=True)  # geometry only (Mitsuba wants ρ ≤ 1)
    hits = R.cast_rays(ms, *camera_rays(scene.camera))
    ids = R.shape_ids(ms)
    labels = hits.shape_index.reshape(res.layer.shape[:2])
    virt = np.array([i.startswith(MS.VIRTUAL_PREFIX) for i in ids])[np.maximum(labels, 0)]
    m = virt & (labels >= 0) & res.coverage & _interior(labels)
    p, n = hits.position[m.ravel()], hits.normal[m.ravel()]
    E_cpu = sh9_irradiance(interpolate(lay, coeffs, p), n)
    np.testing.assert_allclose(res.layer[..., :3][m], E_cpu, rtol=2e-4)


@pytest.mark.gl
def test_object_outside_the_probe_region_is_clamped_and_logged(setups, caplog):

    scene, lay, coeffs, _ = setups["courtyard"]
    v = scene.virtual_objects[0]
    away = dataclasses.replace(
        v, pose=Pose(translation_m=(-3.0, 0.0, -1.0), rotation_deg=(0, 0, 0), scale=v.pose.scale)
    )
    far_scene = dataclasses.replace(scene, virtual_objects=[away])
    with caplog.at_level(logging.WARNING, logger="ibl_dr.render.realtime"):
        with RealtimeRenderer(far_scene, lay) as r:
            res = r.render(dataclasses.replace(_lighting(scene, CASES[0][1], coeffs), sun=False))
    assert "outside the probe region" in caplog.text
    obj = res.layer[res.coverage][:, :3]
    assert len(obj) > 100 and np.all(np.isfinite(obj)) and np.all(obj > 0)


def test_shaders_ship_as_package_data_with_their_includes_expanded():
    """Every ``.glsl`` file of the three packages that hold shaders matches their package-data
    glob in pyproject.toml (so a wheel holds it) and expands to a whole GLSL 3.30 source: no
    include left, the shared pieces once."""
    conf = tomllib.loads((ROOT / "pyproject.toml").read_text())
    data = conf["tool"]["setuptools"]["package-data"]
    for package, least in (("ibl_dr.render", 11), ("ibl_dr.core", 1), ("ibl_dr.offline", 1)):
        names = shader_names(package)
        assert len(names) >= least, package
        assert all(any(fnmatch.fnmatch(f"shaders/{n}", g) for g in data[package]) for n in names)
        for n in names:
            src = shader_source(n, package)
            assert "#include" not in src, n
            assert src.startswith("#version 330 core\n") or n in (
                "probe_irradiance.glsl",
                "shadow_map.glsl",
            ), n
    obj = shader_source("object.frag.glsl", "ibl_dr.render")
    assert obj.count("vec3 probe_irradiance(") == 1 and obj.count("float sm_lit(") == 1
    with pytest.raises(FileNotFoundError):
        shader_source("no_such_shader.glsl", "ibl_dr.render")


def test_probe_shader_evaluates_the_sh9_polynomials_of_envmap():
    """One SH9 definition: the shader's basis polynomials, times :data:`SH9_C` (folded into the
    uploaded coefficients), are :func:`sh9_basis`."""
    src = shader_source("probe_irradiance.glsl", "ibl_dr.render")
    poly = " ".join(src.split("float y[9] = float[9](", 1)[1].split(");", 1)[0].split())
    d = np.random.default_rng(0).normal(size=(50, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    n = types.SimpleNamespace(x=d[:, 0], y=d[:, 1], z=d[:, 2])
    y = np.stack(np.broadcast_arrays(*eval(poly, {}, {"n": n})), axis=-1)
    np.testing.assert_allclose(SH9_C * y, sh9_basis(d), rtol=1e-12, atol=1e-15)


def test_composite_and_its_shape_check():

    layer = np.zeros((2, 3, 4), np.float32)
    layer[..., :3] = 0.5
    layer[0, 0] = (2.0, 3.0, 4.0, 1.0)  # an object pixel: its radiance, whatever the background
    bg = np.full((2, 3, 3), 10.0, np.float32)
    out = composite(layer, bg)
    np.testing.assert_array_equal(out[0, 0], [2.0, 3.0, 4.0])
    np.testing.assert_array_equal(out[1, 2], [5.0, 5.0, 5.0])  # darkened by k = 0.5
    with pytest.raises(ValueError, match="background"):
        composite(layer, bg[:1])


def test_supersampled_resolve_composites_as_the_mean_of_its_samples():
    """``P + K·B`` of the resolved pixels equals the mean of the samples' own composites over
    the same background — also where an object edge and a shadow edge share a pixel."""

    rng = np.random.default_rng(3)
    s, h, w = 3, 5, 7
    x = rng.uniform(0.1, 4.0, (s * h, s * w, 4)).astype(np.float32)
    x[..., 3] = (rng.random((s * h, s * w)) < 0.4).astype(np.float32)  # coverage is 0 or 1
    B = rng.uniform(0.0, 3.0, (h, w, 3)).astype(np.float32)
    res = resolve_supersampled(x, s)
    want = composite(x, np.repeat(np.repeat(B, s, 0), s, 1)).reshape(h, s, w, s, 3).mean((1, 3))
    np.testing.assert_allclose(res.composite(B), want, rtol=1e-5)
    A = x[..., 3].reshape(h, s, w, s).mean((1, 3))
    np.testing.assert_allclose(res.layer[..., 3], A, rtol=1e-6)
    np.testing.assert_array_equal(res.coverage, A > 0.5)
    mixed = (A > 0) & (A < 1)
    assert mixed.sum() > 10  # the case this format exists for
    with pytest.raises(ValueError, match="background"):
        res.composite(B[:1])


@pytest.mark.gl
@pytest.mark.mitsuba
def test_supersampled_render_antialiases_the_edges_and_keeps_the_rest(setups):
    """2×2 samples: coverage and shadow factors become fractional only on the silhouettes and
    shadow edges of the 1-sample render; fully shadowed real pixels keep its darkening."""
    from scipy import ndimage

    scene, lay, coeffs, c = setups["courtyard"]
    lit = _lighting(scene, CASES[0][1], coeffs)
    with RealtimeRenderer(scene, lay, sky_weight=c) as r1:
        one = r1.render(lit)
    with RealtimeRenderer(scene, lay, sky_weight=c, supersample=2) as r2:
        two = r2.render(lit, keep_stencil=True)
    assert two.layer.shape == one.layer.shape and two.stencil.shape == one.layer.shape[:2]
    assert iou(two.coverage, one.coverage) >= 0.95
    A, K = two.layer[..., 3], two.background_factor
    shade1 = one.shadow_on_real()
    edge = ndimage.binary_dilation(shade1, iterations=1) & ~ndimage.binary_erosion(shade1)
    edge |= ndimage.binary_dilation(one.coverage, iterations=1) & ~ndimage.binary_erosion(
        one.coverage
    )
    frac_A = (A > 0) & (A < 1)
    frac_K = (A == 0) & np.any((K > 1e-6) & (K < 1 - 1e-6), axis=-1) & ~shade1
    assert frac_A.sum() > 50 and np.mean(edge[frac_A]) > 0.95
    # fractional shadow outside the 1-sample shadow: only beside it (or beside the object)
    assert np.mean(edge[frac_K]) > 0.95
    deep = ndimage.binary_erosion(shade1, iterations=2) & (A == 0)  # the shadow is thin here
    assert deep.sum() > 30
    np.testing.assert_allclose(K[deep], one.layer[..., :3][deep], rtol=1e-5)


@pytest.mark.gl
@pytest.mark.mitsuba
def test_render_command_writes_the_augmented_frame(offline_quick_parking, tmp_path):
    """``ibl-dr render`` end to end on a frame made by the model itself (overcast: sky light
    only) — the sun is reported hidden, no shadows are drawn, the outputs are finite; a frame of
    the wrong size is a clear error."""

    off = offline_quick_parking
    rho = read_exr(off / "camera_albedo.exr").astype(np.float64)
    c = read_exr(off / "camera_sky_weight.exr").astype(np.float64)
    Pa = np.array([0.3, 0.35, 0.4])
    frame = tmp_path / "overcast.exr"
    write_exr(frame, (rho / np.pi * c * Pa).astype(np.float32))
    out = tmp_path / "out"
    scene = str(ROOT / "scenes" / "parking")
    assert main(["render", scene, str(frame), "--offline", str(off), "--out", str(out)]) == 0
    hdr = read_exr(out / "augmented.exr")
    assert hdr.shape == (480, 640, 3) and np.all(np.isfinite(hdr))
    import json

    rep = json.loads((out / "render.json").read_text())
    assert rep["sun_visible"] is False
    assert np.all(np.asarray(rep["Pa"]) > 0)  # (the estimate's accuracy: test_frame_estimate)
    assert any("suzanne: shadow map" in line for line in rep["casters"])
    # supersampled: the same frame but on the object's silhouette (no sun: no shadow edges)
    out2 = tmp_path / "out2"
    argv = ["render", scene, str(frame), "--offline", str(off), "--out", str(out2)]
    assert main([*argv, "--supersample", "2"]) == 0
    hdr2 = read_exr(out2 / "augmented.exr")
    assert json.loads((out2 / "render.json").read_text())["supersample"] == 2
    from scipy import ndimage

    changed = np.any(np.abs(hdr2 - hdr) > 1e-6 * np.abs(hdr), axis=-1)
    touched = np.any(hdr != read_exr(frame), axis=-1)  # the object and its sky occlusion
    assert 0 < changed.sum() < touched.sum()
    assert not changed[~ndimage.binary_dilation(touched, iterations=2)].any()
    small = tmp_path / "small.exr"
    write_exr(small, np.ones((10, 12, 3), np.float32))
    code = main(["render", scene, str(small), "--offline", str(off), "--out", str(out)])
    assert code == 2


@pytest.mark.gl
def test_optional_specular_adds_a_highlight_on_sunlit_pixels_only(setups):

    scene, lay, coeffs, _ = setups["courtyard"]
    lit = _lighting(scene, CASES[0][1], coeffs)
    with RealtimeRenderer(scene, lay) as r:
        diffuse = r.render(lit)
    with RealtimeRenderer(scene, lay, specular=(0.0, 20.0)) as r:
        zero = r.render(lit)
    with RealtimeRenderer(scene, lay, specular=(0.3, 20.0)) as r:
        shiny = r.render(lit)
        amb = r.render(dataclasses.replace(lit, sun=False))
    np.testing.assert_array_equal(zero.layer, diffuse.layer)
    cov = diffuse.coverage
    d_rgb, s_rgb = diffuse.layer[..., :3][cov], shiny.layer[..., :3][cov]
    assert np.all(s_rgb >= d_rgb * (1 - 1e-6))
    sunlit = np.any(diffuse.layer[..., :3] > amb.layer[..., :3] * (1 + 1e-4), axis=-1)[cov]
    gain = np.any(s_rgb > d_rgb * (1 + 1e-4), axis=-1)
    assert gain.any() and not (gain & ~sunlit).any()
    with pytest.raises(ValueError, match="specular"):
        RealtimeRenderer(scene, lay, specular=(2.0, 10.0))


def test_caster_with_degenerate_and_duplicate_faces_is_cleaned_and_closed():

    m = box((0, 1, 0), (1, 2, 1))
    v = np.concatenate([m.vertices, m.vertices[:1]])  # a duplicate vertex
    extra = np.array([[0, 0, 1], [0, 1, 2], len(m.vertices) + np.array([0, 0, 0])])
    f = np.concatenate([m.faces, m.faces[:2], extra % len(v)])  # duplicates and degenerates
    c = prepare_caster("dirty box", TriangleMesh(v, f))
    assert c.closed and len(c.faces) == 12
    vol = finite_volume_mesh(c, np.array([0.2, 0.9, 0.3]), 50.0)
    assert vol.is_watertight and vol.volume > 0
    with pytest.raises(ValueError, match="no faces"):
        prepare_caster("empty", TriangleMesh(np.zeros((3, 3)), np.zeros((0, 3), int)))


@pytest.mark.gl
def test_zero_size_camera_is_refused(setups):

    scene, lay, _, _ = setups["courtyard"]
    cam = dataclasses.replace(scene.camera, resolution=(0, 480))
    with pytest.raises(ValueError, match="resolution"):
        RealtimeRenderer(dataclasses.replace(scene, camera=cam), lay)


@pytest.mark.gl
@pytest.mark.mitsuba
def test_sky_occlusion_darkens_the_ground_beside_the_object_even_without_sun(setups):
    """The objects' sky occlusion: in [0, 1], largest at the statue's base, 0 far away; the
    renderer removes that fraction of the ambient — with the sun hidden the ground beside the
    statue gets ``k = 1 − ao`` exactly; with the sun out, sunlit ground beside it loses only the
    ambient part (``k`` closer to 1)."""

    scene, lay, coeffs, c = setups["courtyard"]
    ao = object_sky_occlusion(scene, rays=64)
    assert ao.min() >= 0 and ao.max() <= 1 and ao.max() > 0.2
    assert ao[:40].max() == 0  # the top rows: walls far from the statue
    lit = _lighting(scene, "2026-06-21T13:00:00", coeffs)
    with RealtimeRenderer(scene, lay, sky_weight=c, sky_occlusion=ao) as r:
        hidden = r.render(dataclasses.replace(lit, sun=False))
        sunny = r.render(lit)
    with RealtimeRenderer(scene, lay, sky_weight=c) as r:
        sun_shadow = r.render(lit).shadow_on_real()  # without the occlusion: the sun shadow
    near = (ao > 0.05) & ~hidden.coverage
    np.testing.assert_allclose(hidden.layer[..., 0][near], 1 - ao[near], rtol=1e-6)
    lit_near = near & ~sun_shadow & ~sunny.coverage
    assert lit_near.sum() > 50
    kd = sunny.layer[..., 0][lit_near]
    assert np.all(kd >= 1 - ao[lit_near] - 1e-6) and np.all(kd < 1)
    assert np.mean(kd > 1 - ao[lit_near] + 1e-3) > 0.9  # the sun's part stays


@pytest.mark.gl
def test_darkening_keeps_the_sun_bounce_a_blocked_sun_leaves(setups):
    """With the camera-space bounce basis ``b`` set, the factor in the object's sun shadow is
    ``(c·Pa + b·Pd)/(c·Pa + b·Pd + Pd·n·l)``: checked against the factor without it,
    ``k₀ = c·Pa/(c·Pa + Pd·n·l)``, which gives ``Pd·n·l = c·Pa·(1/k₀ − 1)`` per pixel."""

    scene, lay, coeffs, c = setups["courtyard"]
    lit = _lighting(scene, CASES[0][1], coeffs)
    b = np.full(c.shape, 0.2)
    with RealtimeRenderer(scene, lay, sky_weight=c) as r:
        k0 = r.render(lit)
        r.set_bounce(b)
        kb = r.render(lit)
        r.set_bounce(None)
        back = r.render(lit)
    np.testing.assert_array_equal(back.layer, k0.layer)
    m = k0.shadow_on_real()
    assert m.sum() > 100
    a = (c * lit.Pa)[m]
    direct = a * (1 / k0.layer[..., :3][m] - 1)
    want = (a + 0.2 * lit.Pd) / (a + 0.2 * lit.Pd + direct)
    np.testing.assert_allclose(kb.layer[..., :3][m], want, rtol=1e-5)
    with pytest.raises(ValueError, match="bounce"):
        RealtimeRenderer.set_bounce(r, np.zeros((2, 2, 3)))


# --------------------------------------------------------------------------- self-occlusion


def test_multi_bounce_fill_is_bounded_by_the_visibility_and_one():

    V = np.linspace(0.0, 1.0, 101)
    for rho in (0.0, 0.3, 0.6, 0.9):
        f = multi_bounce(V, (rho, rho, rho))
        assert f.shape == (101, 3) and np.all(f >= V[:, None] - 1e-12) and np.all(f <= 1)
        assert np.all(np.diff(f[:, 0]) >= -1e-12)  # more visible: more light
        # the published fit's a + b + c = 0.9996 + 0.0005·ρ: 1 to within 4e−4 at V = 1
        np.testing.assert_allclose(f[[0, -1], 0], [0.0, 1.0], atol=5e-4)
    dark, light = multi_bounce(V, (0.1,) * 3), multi_bounce(V, (0.8,) * 3)
    assert np.all(light >= dark - 1e-12)  # a lighter occluder gives back more


@pytest.mark.mitsuba
def test_self_visibility_is_one_on_a_convex_object_and_below_it_in_creases(tmp_path):
    import trimesh

    scene = load_scene(ROOT / "scenes" / "courtyard")
    bunny = object_self_visibility(scene, rays=64)[0]
    assert bunny.ndim == 1 and np.all((bunny >= 0) & (bunny <= 1)) and 0.8 < bunny.mean() < 1
    assert np.mean(bunny < 0.7) > 0.01  # the creases (legs, ears) see themselves
    ico = tmp_path / "ico.obj"
    trimesh.creation.icosphere(subdivisions=2, radius=0.3).export(ico)
    v = dataclasses.replace(scene.virtual_objects[0], mesh_file=ico)
    sphere = object_self_visibility(dataclasses.replace(scene, virtual_objects=(v,)), rays=64)[0]
    np.testing.assert_array_equal(sphere, 1.0)  # a convex object never sees itself


@pytest.mark.mitsuba
def test_sun_fill_is_bounded_by_the_occluded_fraction_and_the_ground_term_only_removes(tmp_path):
    """The fill's light of the objects' sunlit parts, ``1/M·Σ ρ_h·max(n·l, 0)·s`` (the real
    surfaces black): 0 where no ray hits the object, ≤ ``ρ·(1 − V)``, > 0 somewhere under a high
    sun. With the real albedos the ground the object shades comes off: never more fill, less
    somewhere (the ground under the statue, sunlit without it)."""

    scene = load_scene(ROOT / "scenes" / "courtyard")
    black = {s.name: (0.0, 0.0, 0.0) for s in scene.surfaces}
    grey = {s.name: (0.5, 0.5, 0.5) for s in scene.surfaces}
    so0 = object_self_occlusion(scene, rays=32, surface_albedo=black)
    so = object_self_occlusion(scene, rays=32, surface_albedo=grey)
    (V,) = so0.V
    rho = np.asarray(scene.virtual_objects[0].albedo)
    l = direction_from_angles(50.0, 200.0)
    (G,) = so0.sun_fill(l)
    assert G.shape == (len(V), 3) and np.all(G >= 0)
    assert np.all(G <= rho * (1 - V[:, None]) + 1e-6)
    assert np.all(G[V == 1] == 0) and np.mean(G[:, 0] > 0.01) > 0.01
    (G_ground,) = so.sun_fill(l)
    assert np.all(G_ground <= G + 1e-7) and np.mean(G_ground[:, 0] < G[:, 0] - 1e-3) > 0.01
    (G_below,) = so0.sun_fill(np.array([0.0, -1.0, 0.0]))
    assert np.all(G_below <= rho * (1 - V[:, None]) + 1e-6)


@pytest.mark.gl
def test_sun_fill_adds_rho_pd_fill_over_pi_in_sun_only(setups):
    """A constant fill ``f`` adds ``ρ/π·Pd·f`` to every object pixel with the sun out, shadowed
    or not (the sun's light by way of nearby surfaces), and nothing with the sun hidden; an
    ambient offset ``ΔE`` adds ``ρ/π·ΔE`` either way."""

    scene, lay, coeffs, c = setups["courtyard"]
    lit = _lighting(scene, CASES[0][1], coeffs)
    f, dE = np.array([0.1, 0.05, 0.02]), np.array([0.2, 0.1, 0.3])
    with RealtimeRenderer(scene, lay, sky_weight=c) as r:
        base, base_off = r.render(lit), r.render(dataclasses.replace(lit, sun=False))
        fill = lambda l: [np.tile(f, (len(m.vertices), 1)) for _, m in r.virtual]  # noqa: E731
    with RealtimeRenderer(scene, lay, sky_weight=c, self_sun_fill=fill) as r:
        filled, filled_off = r.render(lit), r.render(dataclasses.replace(lit, sun=False))
        r.set_ambient_offset([np.tile(dE, (len(m.vertices), 1)) for _, m in r.virtual])
        offset_off = r.render(dataclasses.replace(lit, sun=False))
    cov = base.coverage & filled.coverage
    rho = np.asarray(scene.virtual_objects[0].albedo)
    want = rho / np.pi * lit.Pd * f
    np.testing.assert_allclose(
        (filled.layer - base.layer)[..., :3][cov], np.broadcast_to(want, (cov.sum(), 3)),
        rtol=1e-4, atol=1e-6,
    )  # fmt: skip
    np.testing.assert_array_equal(filled_off.layer, base_off.layer)
    np.testing.assert_allclose(
        (offset_off.layer - base_off.layer)[..., :3][cov],
        np.broadcast_to(rho / np.pi * dE, (cov.sum(), 3)), rtol=1e-4, atol=1e-6,
    )  # fmt: skip


@pytest.mark.gl
def test_sun_fill_is_recomputed_only_past_its_threshold(setups):
    """The fill is smooth in ``l``: a sun 0.1° away reuses it, one 1° away recomputes it."""

    scene, lay, coeffs, c = setups["courtyard"]
    calls = []

    def fill(l):
        calls.append(l)
        return [np.zeros((len(m.vertices), 3)) for _, m in r.virtual]

    assert 0.1 < FILL_THRESHOLD_DEG < 1.0
    with RealtimeRenderer(scene, lay, sky_weight=c, self_sun_fill=fill) as r:
        for el in (40.0, 40.1, 41.0):
            l = direction_from_angles(el, 200.0)
            r.render(dataclasses.replace(_lighting(scene, CASES[0][1], coeffs), l=l))
    assert len(calls) == 2 and calls[1] @ direction_from_angles(41.0, 200.0) > 1 - 1e-12


@pytest.mark.gl
def test_self_visibility_scales_the_ambient_per_vertex(setups):

    scene, lay, coeffs, c = setups["courtyard"]
    lit = dataclasses.replace(_lighting(scene, CASES[0][1], coeffs), sun=False)
    with RealtimeRenderer(scene, lay, sky_weight=c) as r:
        full = r.render(lit)
        half_vis = [np.full((len(m.vertices), 3), 0.5) for _, m in r.virtual]
    with RealtimeRenderer(scene, lay, sky_weight=c, self_visibility=half_vis) as r:
        half = r.render(lit)
    cov = full.coverage & half.coverage
    assert cov.sum() > 500
    np.testing.assert_allclose(half.layer[..., :3][cov], 0.5 * full.layer[..., :3][cov], rtol=1e-5)
    with pytest.raises(ValueError, match="self_visibility"):
        RealtimeRenderer(scene, lay, self_visibility=[np.ones((3, 3))])


@pytest.mark.gl
def test_soft_shadows_keep_the_umbra_and_grade_the_edges(setups):
    """Sun samples over the disc: the darkening inside the umbra (2 px from any edge) is, for
    nearly every pixel, the hard shadow's to float rounding; at the edges some pixels take
    values between the hard shadow's two; one sample is the hard shadow exactly."""
    from scipy.ndimage import binary_erosion

    scene, lay, coeffs, c = setups["courtyard"]
    lit = _lighting(scene, CASES[0][1], coeffs)
    with RealtimeRenderer(scene, lay, sky_weight=c) as r:
        hard = r.render(lit)
    with RealtimeRenderer(scene, lay, sky_weight=c, sun_samples=1) as r:
        one = r.render(lit)
    with RealtimeRenderer(scene, lay, sky_weight=c, sun_samples=16) as r:
        soft = r.render(lit)
    np.testing.assert_array_equal(one.layer, hard.layer)
    kh, ks = hard.darkening[..., 0], soft.darkening[..., 0]
    shade = (kh < 1) & ~hard.coverage
    umbra = binary_erosion(shade, iterations=2)
    assert umbra.sum() > 30, umbra.sum()
    # the disc's penumbra may reach 2 px in (the next test checks every pixel)
    assert np.mean(np.abs(ks[umbra] - kh[umbra]) < 2e-6) >= 0.9
    inside = kh[umbra].mean()
    between = ~hard.coverage & ~soft.coverage & (ks > inside + 0.02) & (ks < 1 - 0.02) & ~shade
    between |= shade & (ks > kh + 0.02)
    assert between.sum() > 10


@pytest.mark.gl
def test_soft_shadows_are_the_mean_light_of_their_sun_samples(setups):
    """With sun samples the light left on a real pixel, ``k·B``, is the mean over the samples
    of what each one's hard shadows leave, ``k_i·B_i`` with ``B_i = c·Pa + r_i·Pd·max(n·l_i,
    0)`` (``r_i``: outside the real shadow volumes of ``l_i``) — in a real caster's penumbra
    too, where the objects take only the share of the sun the real scene leaves. Tolerance:
    the soft pass's direct term uses the disc's centre, ``|n·l_i − n·l| ≤ sin(sun radius)``."""

    scene, lay, coeffs, c = setups["courtyard"]
    lit = _lighting(scene, CASES[0][1], coeffs)
    K = 8
    n = np.nan_to_num(O.camera_gbuffer(scene).normal.astype(np.float64))
    amb = c * lit.Pa
    light = B_mean = 0.0
    r_sum = np.zeros(n.shape[:2])
    with RealtimeRenderer(scene, lay, sky_weight=c) as r:
        for d in sun_disc_directions(lit.l, K):
            res = r.render(dataclasses.replace(lit, l=d), keep_stencil=True)
            r_i = (res.stencil & REAL_FLAG) == 0
            B_i = amb + r_i[..., None] * lit.Pd * np.maximum(n @ d, 0.0)[..., None]
            light = light + res.darkening * B_i / K
            B_mean = B_mean + B_i / K
            r_sum += r_i
    with RealtimeRenderer(scene, lay, sky_weight=c, sun_samples=K) as r:
        soft = r.render(lit)
    real = ~soft.coverage & np.all(B_mean > 0, axis=-1)
    want = light[real] / B_mean[real]
    got = soft.darkening[real]
    # the penumbra of a real caster across the objects' shadow: the case of this test
    crossing = (r_sum[real] > 0) & (r_sum[real] < K) & (want[:, 0] < 0.9)
    assert crossing.sum() > 20, crossing.sum()
    tol = np.sin(np.radians(SUN_RADIUS_DEG)) * (lit.Pd / amb[real]).max()
    np.testing.assert_allclose(got, want, atol=float(tol))


@pytest.mark.gl
@pytest.mark.parametrize("case", [0, 1], ids=[c[0] for c in CASES])
def test_soft_shares_are_rebuilt_when_the_sun_moves_and_keep_the_occlusion(setups, case):
    """The sun samples' shares are kept per sun: a render at ``l₁``, one at ``l₂``, and ``l₁``
    again give the first image exactly, and ``l₂`` matches a fresh renderer's. With the
    objects' sky occlusion on, the soft darkening equals the hard one to float rounding
    away from every shadow edge (3 px: the disc's penumbra reaches 2 px, the previous tests),
    where all samples agree: the soft pass removes the same ambient share ``a·c·Pa/B``. (The
    parking's suzanne casts through the shadow map, one for all samples: its shadow's edges
    too.)"""
    from scipy.ndimage import binary_dilation

    name, when = CASES[case]
    scene, lay, coeffs, c = setups[name]
    lit1 = _lighting(scene, when, coeffs)
    lit2 = _lighting(scene, when[:11] + "13:00:00", coeffs)
    H, W = c.shape[:2]
    ao = np.zeros((H, W), np.float32)
    ao[H // 3 :, W // 4 : 3 * W // 4] = 0.25  # any occlusion: the renderer takes it as given
    with RealtimeRenderer(scene, lay, sky_weight=c, sky_occlusion=ao, sun_samples=8) as r:
        a, b, a2 = r.render(lit1), r.render(lit2), r.render(lit1)
    with RealtimeRenderer(scene, lay, sky_weight=c, sky_occlusion=ao, sun_samples=8) as r:
        b_fresh = r.render(lit2)
    with RealtimeRenderer(scene, lay, sky_weight=c, sky_occlusion=ao) as r:
        hard = r.render(lit1, keep_stencil=True)
    np.testing.assert_array_equal(a2.layer, a.layer)
    np.testing.assert_array_equal(b_fresh.layer, b.layer)
    assert np.abs(a.layer - b.layer).max() > 0.1  # the shadow moved
    real = ~hard.coverage & ~a.coverage
    sets = [hard.shadow_on_real() & (hard.darkening[..., 0] < 0.9), (hard.stencil & REAL_FLAG) > 0]
    edges = np.logical_or.reduce(
        [binary_dilation(m, iterations=3) & binary_dilation(~m, iterations=3) for m in sets]
    )
    far = real & ~edges
    occluded_shadow = far & (ao > 0) & sets[0]
    occluded_lit = far & (ao > 0) & ~sets[0] & ~sets[1]
    assert occluded_shadow.sum() > 30 and occluded_lit.sum() > 300
    np.testing.assert_allclose(a.darkening[far], hard.darkening[far], atol=1e-5)


@pytest.mark.gl
@pytest.mark.parametrize("case", [0, 1], ids=[c[0] for c in CASES])
def test_frame_window_renders_the_whole_frame_bit_for_bit(setups, case):
    """Drawing every pass in the renderer's frame window (the objects, their shadows over the
    sun's disc inside the scene's box, the occlusion's window) gives the whole frame's layer
    bit for bit — for suns high and low, hard and soft shadows, with and without the objects'
    sky occlusion, each shadow set off in turn and the sun hidden — while the window is a
    small part of the frame at the scene's own time."""

    name, when = CASES[case]
    scene, lay, coeffs, c = setups[name]
    H, W = c.shape[:2]
    ao = np.zeros((H, W), np.float32)
    ao[H // 2 :, W // 3 : 2 * W // 3] = 0.2
    day = when[:11]
    states = [{}, {"real_shadows": False}, {"virtual_shadows": False}, {"sun": False}]
    for kw in ({}, {"sky_occlusion": ao}, {"sun_samples": 8}):
        with (
            RealtimeRenderer(scene, lay, sky_weight=c, **kw) as fast,
            RealtimeRenderer(scene, lay, sky_weight=c, frame_window=False, **kw) as whole,
        ):
            for t in (when, day + "13:00:00", day + "07:45:00"):
                for state in states:
                    lit = _lighting(scene, t, coeffs, **state)
                    a, b = fast.render(lit, keep_stencil=True), whole.render(lit, keep_stencil=True)
                    np.testing.assert_array_equal(a.layer, b.layer, err_msg=f"{t} {state} {kw}")
                    np.testing.assert_array_equal(a.stencil[a.coverage], b.stencil[b.coverage])
            assert whole.window is None
            fast.render(_lighting(scene, when, coeffs))
            assert fast.window[2] * fast.window[3] < 0.5 * W * H, fast.window


# --------------------------------------------------------------------------- object materials


def _material_scene(tmp_path: Path, kind: str):
    """The courtyard with its statue's own colour taken from its mesh file (no ``albedo`` in
    scene.toml): the bunny unwrapped by xatlas with a smooth base-colour texture (sRGB PNG in the
    GLB, a factor of 0.9), or with vertex colours (glTF ``COLOR_0``)."""
    import shutil

    import PIL.Image
    import trimesh
    import xatlas

    d = tmp_path / kind
    shutil.copytree(ROOT / "scenes" / "courtyard", d)
    m = trimesh.load(str(d / "models" / "bunny.glb"), force="mesh", process=False)
    vmap, faces, uv = xatlas.parametrize(m.vertices.astype(np.float32), m.faces.astype(np.uint32))
    v = np.asarray(m.vertices)[vmap]
    if kind == "texture":
        y, x = np.mgrid[0:64, 0:64] / 63.0
        img = np.stack([0.3 + 0.6 * x, 0.3 + 0.5 * y, 0.8 - 0.5 * x * y], -1)
        png = PIL.Image.fromarray(np.round(img * 255).astype(np.uint8))
        mat = trimesh.visual.material.PBRMaterial(baseColorTexture=png,
                                                  baseColorFactor=[230, 230, 230, 255])  # fmt: skip
        visual = trimesh.visual.TextureVisuals(uv=uv, material=mat)
    else:
        t = (v - v.min(0)) / np.ptp(v, axis=0)
        rgb = np.stack([0.2 + 0.7 * t[:, 0], 0.3 + 0.6 * t[:, 1], 0.9 - 0.6 * t[:, 2]], -1)
        visual = trimesh.visual.ColorVisuals(vertex_colors=np.round(rgb * 255).astype(np.uint8))
    out = trimesh.Trimesh(v, faces, visual=visual, process=False)
    out.export(str(d / "models" / "bunny.glb"))
    text = (d / "scene.toml").read_text()
    assert "albedo = [" in text.split("[[virtual_objects]]")[1]
    head, tail = text.split("[[virtual_objects]]")
    tail = "\n".join(ln for ln in tail.splitlines() if not ln.startswith("albedo = ["))
    (d / "scene.toml").write_text(head + "[[virtual_objects]]" + tail + "\n")
    return load_scene(d)


@pytest.mark.gl
@pytest.mark.mitsuba
@pytest.mark.parametrize("kind", ["texture", "vertex_colors"])
def test_object_material_matches_mitsuba(setups, tmp_path, kind):
    """An object keeps its own material — a base-colour texture or vertex colours — in the
    real-time render and in Mitsuba alike: the lit pixels agree to 1 % as for a constant albedo
    (the same criterion as :func:`test_render_matches_mitsuba`), and the colour does vary."""
    scene = _material_scene(tmp_path, kind)
    mat = scene.virtual_objects[0].material
    assert mat is not None and (mat.texture is not None) == (kind == "texture")
    _, lay, coeffs, c = setups["courtyard"]
    lit = _lighting(scene, CASES[0][1], coeffs)
    ref = reference_layer(scene, lay, lit, sky_weight=c)
    with RealtimeRenderer(scene, lay, lookup="pixel", sky_weight=c) as r:
        res = r.render(lit, keep_stencil=True)
        amb = r.render(dataclasses.replace(lit, sun=False))
    gl_lit = np.any(res.layer[..., :3] > amb.layer[..., :3] * (1 + 1e-4), axis=-1)
    m = ref.lit & gl_lit & res.coverage & _interior(ref.labels)
    assert m.sum() > 50
    got, want = res.layer[..., :3][m], ref.layer[..., :3][m]
    rel = np.abs(got - want) / want
    assert rel.mean() <= 0.01, f"{kind}: mean relative error {rel.mean():.4%}"
    chroma = want / want.sum(-1, keepdims=True)
    assert np.ptp(chroma[:, 0]) > 0.1  # the material's colour varies over the object
