"""Mitsuba scene building: cameras, G-buffers and the equirect sensor agree with our geometry."""

from pathlib import Path

import numpy as np
import pytest

from ibl_dr.core.conventions import look_at, pixel_directions
from ibl_dr.mitsuba import build as MS
from ibl_dr.mitsuba import wrappers as R
from ibl_dr.offline.capture import read_capture
from ibl_dr.offline.transport import camera_gbuffer, camera_rays, envmap_gbuffer
from ibl_dr.scene.spec import Camera, load_scene
from ibl_dr.scene.sun import sun_position

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.mitsuba


@pytest.fixture(scope="module")
def courtyard():
    return load_scene(ROOT / "scenes" / "courtyard")


def _mitsuba_pixel_rays(camera: Camera, pixels):
    import drjit as dr

    mi = R.mi()
    sensor = mi.load_dict(MS.perspective_sensor_dict(camera))
    w, h = camera.resolution
    pos = np.array([[(j + 0.5) / w, (i + 0.5) / h] for i, j in pixels], dtype=np.float32)
    n = len(pixels)
    ray, _ = sensor.sample_ray(0.0, 0.5, mi.Point2f(pos[:, 0], pos[:, 1]), dr.zeros(mi.Point2f, n))
    return R.to_numpy(ray.o), R.to_numpy(ray.d)


@pytest.mark.parametrize("principal", [None, (40.0, 20.0)])
def test_camera_rays_match_mitsuba_perspective_sensor(principal):

    w, h = 96, 64
    fy = h / (2 * np.tan(np.radians(50) / 2))
    cx, cy = principal or (w / 2, h / 2)
    cam = Camera(
        resolution=(w, h),
        fx=fy,
        fy=fy,
        cx=cx,
        cy=cy,
        world_from_camera=look_at([3, 1.6, 4], [0, 0.5, 0]),
    )
    pixels = [(0, 0), (0, w - 1), (h - 1, 0), (h - 1, w - 1), (h // 2, w // 2), (10, 70)]
    o_mi, d_mi = _mitsuba_pixel_rays(cam, pixels)
    o, d = camera_rays(cam)
    idx = [i * w + j for i, j in pixels]
    # Mitsuba starts its rays at the near clip plane: the origin lies on our ray.
    off = np.cross(o_mi - o[idx], d[idx])
    assert np.abs(off).max() < 1e-5
    u = d_mi / np.linalg.norm(d_mi, axis=1, keepdims=True)
    sin_angle = np.linalg.norm(np.cross(u, d[idx]), axis=1)  # arccos loses float32 precision
    assert np.all(np.sum(u * d[idx], axis=1) > 0)
    assert np.degrees(np.arcsin(sin_angle)).max() < 1e-3


def test_envmap_gbuffer_sees_the_ground_below_and_sky_above(courtyard):

    g = envmap_gbuffer(courtyard, height=64, width=128)
    ground = courtyard.surfaces[0].name
    k = g.surface_names.index(ground)
    # Straight down (last row): the pavement, 1.5 m below, normal up.
    assert np.all(g.surface_id[-1] == k)
    np.testing.assert_allclose(g.distance[-1], courtyard.capture.position_m[1], rtol=1e-4)
    np.testing.assert_allclose(g.normal[-1], np.tile([0, 1, 0], (128, 1)), atol=1e-5)
    # Straight up: open sky over the courtyard.
    assert np.all(g.sky[0]) and np.all(g.surface_id[0] == -1) and np.all(np.isinf(g.distance[0]))
    # Positions lie at distance along the texel directions.

    d = pixel_directions(64, 128)
    hit = ~g.sky
    p = np.asarray(courtyard.capture.position_m) + d[hit] * g.distance[hit][:, None]
    np.testing.assert_allclose(g.position[hit], p, atol=2e-3)


def test_camera_gbuffer_normals_face_the_camera(courtyard):

    g = camera_gbuffer(courtyard)
    w, h = courtyard.camera.resolution
    assert g.shape == (h, w)
    _, d = camera_rays(courtyard.camera)
    hit = ~g.sky.reshape(-1)
    assert np.all(np.sum(g.normal.reshape(-1, 3)[hit] * d[hit], axis=1) <= 1e-6)
    assert hit.mean() > 0.5


def test_sunsky_below_horizon_is_refused():

    with pytest.raises(ValueError, match="below the horizon"):
        MS.sunsky_dict([0.3, -0.1, 0.9])


def test_capture_sun_is_where_the_sun_model_puts_it(courtyard):
    """The embedded capture (path-traced by scripts/build_scenes.py) has its brightest texel
    within one texel of the solar position for the capture time."""

    L = read_capture(courtyard).L
    H, W, _ = L.shape
    i, j = np.unravel_index(np.argmax(L.sum(-1)), (H, W))
    sp = sun_position(courtyard.site, courtyard.capture.time)
    ang = np.degrees(np.arccos(np.clip(pixel_directions(H, W)[i, j] @ sp.direction, -1, 1)))
    assert ang < 180.0 / (H - 1)


@pytest.mark.mitsuba
def test_render_takes_any_non_negative_seed():
    """Mitsuba's seeds are 32-bit: ``reference.render`` derives each pass's modulo 2³², so a
    large seed (e.g. one composed by a caller) works and means what its residue means."""

    mi = R.mi()
    scene = mi.load_dict(
        {
            "type": "scene",
            "light": {"type": "constant", "radiance": {"type": "rgb", "value": 0.5}},
            "integrator": {"type": "path"},
            "sensor": R.equirect_sensor_dict([0.0, 0.0, 0.0], 4, 8),
        }
    )
    big = R.render(scene, spp=1, seed=2**40 + 3)
    assert big.shape == (4, 8, 3) and np.all(np.isfinite(big))
    np.testing.assert_allclose(big, 0.5, rtol=1e-6)  # a constant sky: every sample is 0.5
    with pytest.raises(ValueError, match="seed"):
        R.render(scene, spp=1, seed=-1)


@pytest.mark.parametrize("dtype", [np.float32, np.uint32])
def test_arrays_for_drjit_are_aligned_copies(dtype):
    x = np.arange(3 * 1001, dtype=np.float64).reshape(1001, 3)[:, 1]  # a strided view
    for n in (1, 7, 1001):
        a = R.aligned(x[:n], dtype)
        assert a.ctypes.data % R.ALIGNMENT == 0 and a.flags.c_contiguous and a.dtype == dtype
        np.testing.assert_array_equal(a, x[:n].astype(dtype))


def test_the_same_ray_query_on_new_arrays_runs_the_same_kernel(courtyard):
    # Dr.Jit compiles an input's alignment into the kernel: arrays numpy placed anywhere must
    # not give a new kernel (a compile, and a miss of the on-disk cache in the next process)
    import drjit as dr

    ms = MS.build(courtyard)
    rng = np.random.default_rng(0)
    hashes = set()
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        for n in (1000, 1003, 1010, 1017):
            o = np.tile(courtyard.capture.position_m, (n, 1)) + rng.normal(0, 1e-3, (n, 3))
            d = rng.normal(size=(n, 3))
            dr.kernel_history()  # clears it
            R.blocked(ms, o[1:], d[1:])  # views that start 24 bytes into numpy's buffers
            hashes |= {k["hash"] for k in dr.kernel_history() if k["type"] == dr.KernelType.JIT}
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    assert len(hashes) == 1


@pytest.mark.parametrize("n", [*range(1, 41), 64, 128, 256, 512, 1024, 2048])
def test_stratified_count_is_the_count_multijitter_takes(n):
    sampler = R.mi().load_dict({"type": "multijitter", "sample_count": n})
    assert R.stratified_count(n) == sampler.sample_count()
    assert R.hemisphere_spp(n) >= n


def test_stratified_hemisphere_irradiance_is_less_noisy_and_its_error_calibrated(courtyard):
    """Under a constant sky (radiance 1) the courtyard's walls hide part of each ground and wall
    point's hemisphere: a discontinuous integrand, where stratified rays still beat independent
    ones. The error against a 2 × 4096-ray reference, over ~1000 points: its mean square must be
    well under the independent rays' (measured 0.2–0.5× at 64 rays), and the reported standard
    error must describe it (RMS of error/SE near 1; 2.4 without the calibration, the plain
    σ/√n of stratified samples)."""
    sky = {"type": "constant", "radiance": {"type": "rgb", "value": 1.0}}
    ms = MS.build(courtyard, emitter=sky)
    g = envmap_gbuffer(courtyard, height=32, width=64)
    m = ~g.sky
    p, n = g.position[m].astype(np.float64), g.normal[m].astype(np.float64)
    ref = np.mean(
        [R.hemisphere_irradiance(ms, p, n, spp=4096, seed=50 + k)[0] for k in range(2)], axis=0
    )
    E_s, se_s = R.hemisphere_irradiance(ms, p, n, spp=64, seed=1)
    E_i, se_i = R.hemisphere_irradiance(ms, p, n, spp=64, seed=1, stratified=False)
    mse_s, mse_i = np.mean((E_s - ref) ** 2), np.mean((E_i - ref) ** 2)
    assert mse_s < 0.6 * mse_i
    for E, se in ((E_s, se_s), (E_i, se_i)):
        ok = se[:, 1] > 0
        z = (E - ref)[ok, 1] / se[ok, 1]
        assert ok.sum() > 0.5 * len(p)
        assert 0.75 < np.sqrt(np.mean(z**2)) < 1.35
