"""The equirect mapping, solid angles, transforms and SH — and their agreement with Mitsuba."""

import numpy as np
import pytest

from ibl_dr.core import conventions as C
from ibl_dr.core import envmap as E
from ibl_dr.mitsuba import wrappers as R

SIZES = [(2, 4), (16, 32), (128, 256), (256, 512)]


@pytest.mark.parametrize("H,W", SIZES)
def test_solid_angles_sum_to_4pi(H, W):
    assert abs(C.pixel_solid_angles(H, W).sum() - 4 * np.pi) < 1e-12


def test_uv_direction_round_trip():
    rng = np.random.default_rng(1)
    d = rng.normal(size=(10000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    u, v = C.uv_from_direction(d)
    assert np.all((u >= 0) & (u < 1)) and np.all((v >= 0) & (v <= 1))
    np.testing.assert_allclose(C.direction_from_uv(u, v), d, atol=1e-12)
    u2, v2 = C.uv_from_direction(C.direction_from_uv(u, v))
    np.testing.assert_allclose(np.c_[u2, v2], np.c_[u, v], atol=1e-12)


def test_pixel_round_trip_and_axes():
    H, W = 64, 128
    d = C.pixel_directions(H, W)
    row, col = C.pixel_from_direction(d[1:-1], H, W)  # poles have no longitude
    ii, jj = np.meshgrid(np.arange(1, H - 1), np.arange(W), indexing="ij")
    np.testing.assert_allclose(row, ii, atol=1e-9)
    np.testing.assert_allclose(np.mod(col + 0.5, W) - 0.5, jj, atol=1e-9)
    # u = 0 north (−Z), 0.25 east (+X), 0.5 south (+Z); row 0 zenith.
    np.testing.assert_allclose(C.direction_from_uv(0.0, 0.5), C.NORTH, atol=1e-12)
    np.testing.assert_allclose(C.direction_from_uv(0.25, 0.5), C.EAST, atol=1e-12)
    np.testing.assert_allclose(C.direction_from_uv(0.5, 0.5), -C.NORTH, atol=1e-12)
    np.testing.assert_allclose(d[0, 0], C.UP, atol=1e-12)


def _nearest_texel_reference(d, H, W):
    rr, cc = C.pixel_from_direction(d, H, W)
    return np.clip(np.round(rr), 0, H - 1).astype(int) * W + np.mod(np.round(cc), W).astype(int)


@pytest.mark.parametrize("H", [8, 256])
def test_compiled_texel_lookups_equal_the_convention(H):
    # random lengths, the poles, the seam at u = 0 and texel centres (exact ties of the rounding)
    from ibl_dr.core import kernels

    W = 2 * H
    rng = np.random.default_rng(3)
    d = rng.normal(size=(200_000, 3)) * rng.uniform(1e-3, 1e3, size=(200_000, 1))
    d[:4] = [[0, 1, 0], [0, -1, 0], [0, 0, -1], [1e-9, 0.3, -1]]
    d[4 : 4 + H * W] = C.pixel_directions(H, W).reshape(-1, 3)
    out = np.empty(len(d), np.int64)
    kernels.nearest_texel(d, H, W, out)
    ref = _nearest_texel_reference(d, H, W)
    differ = out != ref  # libm and numpy's SIMD arccos/arctan2 may differ in the last ulp
    assert differ.mean() < 1e-5
    assert np.all(np.abs(out[differ] // W - ref[differ] // W) <= 1)
    # points seen from a capture point, against the farthest hit of their texel
    c = np.array([0.5, 1.5, -2.0])
    far = rng.uniform(1.0, 20.0, size=(H, W))
    far[0] = np.inf
    p = c + d[:50_000] / np.linalg.norm(d[:50_000], axis=1, keepdims=True) * rng.uniform(
        0, 25, size=(50_000, 1)
    )
    p[:3] = [c, [np.nan, 0, 0], [np.inf, 0, 0]]
    out = np.empty(len(p), np.int64)
    kernels.texel_of_points(p, c, far, out)
    v = p - c
    dist = np.linalg.norm(v, axis=1)
    ok = np.isfinite(dist) & (dist > 0)
    t = _nearest_texel_reference(np.where(ok[:, None], v, 1.0), H, W)
    ref = np.where(ok & (dist <= far.ravel()[t] * 1.01 + 0.01), t, -1)
    assert np.all(out[:3] == -1)
    assert (out != ref).mean() < 1e-4


@pytest.mark.parametrize("shape", [(3, 7), (64, 64), (64, 100), (1, 2)])
def test_wrong_aspect_is_rejected(shape):
    with pytest.raises(ValueError, match="equirectangular"):
        C.pixel_solid_angles(*shape)


def test_look_at_is_rigid_and_looks_down_minus_z():
    m = C.look_at([1, 2, 3], [1, 2, -7])
    C.check_rigid(m)
    np.testing.assert_allclose(m[:3, 2], [0, 0, 1], atol=1e-12)  # camera +Z points backwards
    np.testing.assert_allclose(C.invert_rigid(m) @ m, np.eye(4), atol=1e-12)
    with pytest.raises(ValueError, match="parallel"):
        C.look_at([0, 0, 0], [0, 5, 0])
    with pytest.raises(ValueError, match="rotation"):
        C.check_rigid(np.diag([1.0, 1.0, -1.0, 1.0]), name="world_from_camera")


def test_constant_map_irradiance_is_pi_L():
    H, W = 256, 512
    L = np.full((H, W, 3), 2.5)
    rng = np.random.default_rng(0)
    n = rng.normal(size=(20, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    np.testing.assert_allclose(E.irradiance(L, n), np.pi * 2.5, rtol=1e-3)


def test_sh9_constant_and_cosine_lobe_closed_form():
    H, W = 256, 512
    d = C.pixel_directions(H, W)
    # Constant map: only L00 = 2·sqrt(π)·L; irradiance π·L everywhere.
    c = E.sh9_project(np.ones((H, W, 3)))
    np.testing.assert_allclose(c[0], 2 * np.sqrt(np.pi), rtol=1e-4)
    assert np.abs(c[1:]).max() < 1e-3
    # Clamped-cosine lobe around +Y, L = max(y, 0): E(+Y) = 2π/3, E(−Y) = 0 for the exact
    # function (and ∫ max(y,0)·max(x,0) dω = 2/3 for a normal along +X); order-2 SH gives the
    # same to ~1% of the peak (R&H 2001's bound for a clamped cosine).
    L = np.repeat(np.maximum(d[..., 1:2], 0), 3, axis=2)
    e_quad = E.irradiance(L, np.array([[0, 1, 0], [0, -1, 0], [1, 0, 0.0]]))
    np.testing.assert_allclose(e_quad[:, 0], [2 * np.pi / 3, 0, 2 / 3], atol=2e-3)
    e_sh = E.sh9_irradiance(E.sh9_project(L), np.array([[0, 1, 0], [0, -1, 0], [1, 0, 0.0]]))
    np.testing.assert_allclose(e_sh[:, 0], e_quad[:, 0], atol=0.02 * 2 * np.pi / 3)


def test_sh_basis_is_orthonormal_graphics_sign():
    H, W = 256, 512
    Y = E.sh9_basis(C.pixel_directions(H, W))
    dO = C.pixel_solid_angles(H, W)
    G = np.einsum("hwk,hwl,hw->kl", Y, Y, dO)
    np.testing.assert_allclose(G, np.eye(9), atol=2e-3)
    # Graphics convention: Y_1,1 = +0.4886·x (dr.sh_eval's Condon–Shortley phase gives −).
    assert E.sh9_basis(np.array([1.0, 0, 0]))[3] > 0


# --------------------------------------------------------------------------- against Mitsuba


def _mitsuba():

    return R, R.mi()


def _eval_envmap(R, mi, L, d):
    import drjit as dr

    emitter = mi.load_dict(R.envmap_emitter_dict(L))
    si = dr.zeros(mi.SurfaceInteraction3f, d.shape[0])
    si.wi = R.vector3f(-d)
    return R.to_numpy(emitter.eval(si))


@pytest.mark.mitsuba
def test_mitsuba_envmap_evaluates_our_texel_directions_exactly():
    """Mitsuba's envmap, looked up at our texel directions, returns exactly that texel: the two
    mappings (and texel layouts) are the same. The north-pole row is one point (all its texels
    share a direction), so it is excluded; the south-pole row matches."""
    R, mi = _mitsuba()
    H, W = 64, 128
    L = np.random.default_rng(3).random((H, W, 3)).astype(np.float32) + 0.1
    d = C.pixel_directions(H, W).reshape(-1, 3)
    got = _eval_envmap(R, mi, L, d).reshape(H, W, 3)
    np.testing.assert_allclose(got[1:], L[1:], rtol=2e-4)


def _mc_irradiance(R, mi, L, normals, n_samples, seed=0):
    scene = mi.load_dict({"type": "scene", "sky": R.envmap_emitter_dict(L)})
    pts = np.zeros_like(normals)
    return R.emitter_irradiance(scene, pts, normals, n_samples=n_samples, seed=seed)


@pytest.mark.mitsuba
def test_mitsuba_constant_map_irradiance_is_pi_L():
    R, mi = _mitsuba()
    L = np.full((128, 256, 3), 1.7, dtype=np.float32)
    n = np.array([[0, 1, 0], [0, -1, 0], [1, 0, 0], [0.6, 0.0, -0.8]])
    Emc, se = _mc_irradiance(R, mi, L, n, 1 << 23)
    # 8M samples per normal: relative standard error ≈ 1.29/√N ≈ 0.045 % (the clamped cosine over
    # near-uniform sphere sampling has a coefficient of variation √(5/3)), so 0.1 % is > 2σ.
    assert np.all(se / Emc < 5e-4)
    np.testing.assert_allclose(Emc, np.pi * 1.7, rtol=1e-3)
    np.testing.assert_allclose(E.irradiance(L, n), np.pi * 1.7, rtol=1e-3)


@pytest.mark.mitsuba
def test_one_hot_texel_lights_the_expected_direction():
    R, mi = _mitsuba()
    H, W = 64, 128
    i, j = 20, 37
    L = np.zeros((H, W, 3), dtype=np.float32)
    L[i, j] = 1000.0
    want = C.pixel_directions(H, W)[i, j]
    scene = mi.load_dict({"type": "scene", "sky": R.envmap_emitter_dict(L)})
    import drjit as dr

    n_s = 1 << 16
    sampler = mi.load_dict({"type": "independent"})
    sampler.seed(0, n_s)
    ds, w = scene.sample_emitter_direction(
        dr.zeros(mi.Interaction3f, n_s), sampler.next_2d(), False
    )
    d = R.to_numpy(ds.d)
    wt = R.to_numpy(w)[:, 0]
    # Every sample with weight lies within the bilinear footprint (one texel each side).
    row, col = C.pixel_from_direction(d[wt > 0], H, W)
    assert np.all(np.abs(row - i) <= 1.0 + 1e-4) and np.all(np.abs(col - j) <= 1.0 + 1e-4)
    mean_dir = (d * wt[:, None]).sum(0)
    mean_dir /= np.linalg.norm(mean_dir)
    texel = np.pi / (H - 1)
    assert np.degrees(np.arccos(np.clip(mean_dir @ want, -1, 1))) < np.degrees(0.1 * texel)
    # Irradiance it gives a surface facing it: ours (texel solid angle · L) vs Mitsuba's.
    Emc, se = _mc_irradiance(R, mi, L, want[None], 1 << 20)
    ours = E.irradiance(L, want[None])
    np.testing.assert_allclose(Emc, ours, rtol=5e-3 + 4 * float((se / Emc).max()))


@pytest.mark.mitsuba
@pytest.mark.parametrize("H,W", [(128, 256), (256, 512)])
def test_structured_map_irradiance_matches_mitsuba(H, W):
    """A sky-like map (bright band near the horizon, a lobe, darker ground): our quadrature vs
    Mitsuba's emitter sampling, for normals all over the sphere, within 4 standard errors plus
    0.2 % (our box quadrature vs Mitsuba's bilinear reconstruction)."""
    R, mi = _mitsuba()
    d = C.pixel_directions(H, W)
    sun = np.array([0.3, 0.5, -0.81])
    sun /= np.linalg.norm(sun)
    lobe = np.exp(40 * (d @ sun - 1))
    sky = np.where(d[..., 1] > 0, 1.0 + 2.0 * (1 - d[..., 1]) ** 4, 0.3)
    L = ((sky + 50 * lobe)[..., None] * np.array([0.8, 0.9, 1.1])).astype(np.float32)
    rng = np.random.default_rng(5)
    n = rng.normal(size=(12, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    Emc, se = _mc_irradiance(R, mi, L, n, 1 << 19)
    ours = E.irradiance(L, n)
    peak = ours.max()
    assert np.all(np.abs(ours - Emc) <= 4 * se + 2e-3 * peak)
