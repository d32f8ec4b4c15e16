"""Offline maps: albedo, sky weight, shadows, sun bounce, the offline job — against closed forms,
synthetic captures and Mitsuba."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from helpers import open_ground, yard_capture

from ibl_dr.cli.offline import run_offline
from ibl_dr.core.exr import read_exr
from ibl_dr.offline import transport as O
from ibl_dr.offline.albedo import inverse_gi, naive_albedo, smooth_irradiance
from ibl_dr.offline.job import pd_from_shadows
from ibl_dr.offline.sky import complete_sky, fit_sky, sunsky_sky_map
from ibl_dr.offline.transport import SunMapCache
from ibl_dr.scene.spec import load_scene
from ibl_dr.scene.sun import Site, direction_from_angles, sun_beyond, sun_position

ROOT = Path(__file__).resolve().parents[1]


def test_naive_albedo_exact_and_never_divides_by_tiny():
    H, W = 4, 8
    rho = np.full((H, W, 3), 0.4)
    c = np.full((H, W), 0.8)
    s = np.ones((H, W))
    s[0] = 0.0
    ndl = np.full((H, W), 0.5)
    Pa, Pd = np.array([0.2, 0.25, 0.3]), np.array([1.5, 1.2, 0.9])
    L = rho / np.pi * (c[..., None] * Pa + (s * ndl)[..., None] * Pd)
    c[1, 2] = 0.0  # no sky, and sun blocked below: nothing to divide by
    s[1, 2] = 0.0
    r = naive_albedo(L, c=c, s=s, n_dot_l=ndl, Pa=Pa, Pd=Pd, valid=np.ones((H, W), bool))
    assert not r.reliable[1, 2] and np.all(np.isnan(r.rho[1, 2]))
    ok = r.reliable
    np.testing.assert_allclose(r.rho[ok], 0.4, rtol=1e-12)
    assert ok.sum() == H * W - 1


def test_smooth_irradiance_keeps_constants_and_edges():
    H, W = 16, 32
    E = np.ones((H, W, 3))
    sid = np.zeros((H, W), int)
    sid[:, 16:] = 1
    E[:, 16:] = 3.0
    s = np.ones((H, W))
    s[:8, :16] = 0.0
    E[:8, :16] = 0.2
    n = np.zeros((H, W, 3))
    n[..., 1] = 1
    d = np.full((H, W), 5.0)
    rng = np.random.default_rng(0)
    noisy = E * (1 + 0.1 * rng.standard_normal(E.shape))
    out = smooth_irradiance(
        noisy, surface_id=sid, normal=n, distance=d, s=s, mask=np.ones((H, W), bool), radius=3
    )
    # no mixing across surfaces or shadow edges, and the noise goes down
    assert np.abs(out - E).mean() < 0.3 * np.abs(noisy - E).mean()
    assert np.abs(out[:, 14:16] - E[:, 14:16]).max() < 0.1
    assert np.abs(out[7:9, :16] - E[7:9, :16]).max() < 0.12
    # an exact constant stays exact
    out = smooth_irradiance(
        E, surface_id=sid, normal=n, distance=d, s=s, mask=np.ones((H, W), bool)
    )
    np.testing.assert_allclose(out, E, rtol=1e-12)


def test_pd_from_shadows_recovers_pd_exactly():
    rng = np.random.default_rng(1)
    H, W = 40, 80
    s = (rng.random((H, W)) > 0.5).astype(float)
    ndl = rng.uniform(0.3, 1.0, (H, W))
    c = rng.uniform(0.5, 1.0, (H, W))
    Pa, Pd = np.array([0.1, 0.14, 0.24]), np.array([1.4, 1.2, 0.9])
    rho = 0.3
    L = rho / np.pi * (c[..., None] * Pa + (s * ndl)[..., None] * Pd)
    got, k = pd_from_shadows(
        L,
        s=s,
        n_dot_l=ndl,
        c=c[..., None].repeat(3, 2),
        Pa=Pa,
        surface_id=np.zeros((H, W), int),
        mask=np.ones((H, W), bool),
    )
    assert k == 0
    np.testing.assert_allclose(got, Pd, rtol=1e-9)


@pytest.mark.mitsuba
def test_open_ground_sky_weight_is_one_and_bounce_zero(tmp_path):

    scene = open_ground(tmp_path)
    g = O.envmap_gbuffer(scene, height=32, width=64)
    ms = O.real_scene(scene)
    _, far = O.footprint_distance_range(scene, height=32, width=64, mscene=ms)
    m = ~g.sky
    alb = {"ground": [0.3, 0.3, 0.3]}
    V = O.sky_visibility(ms, g, rays=64)
    np.testing.assert_allclose(V[m], 1.0, atol=1e-12)
    c, se = O.sky_weight_path_traced(scene, g, alb, spp=256)
    # an open horizontal plane under a uniform dome receives exactly its irradiance, 1
    assert np.all(np.abs(c[m] - 1.0) <= 5 * se[m] + 1e-3)
    cf = O.sky_weight_fast(ms, scene, g, far, alb, rays=16)
    np.testing.assert_allclose(cf[m], 1.0, atol=1e-9)
    sp = np.array([0.3, 0.8, -0.52])
    sp /= np.linalg.norm(sp)
    b, _ = O.sun_bounce_basis(scene, g, alb, sp, spp=32)
    assert np.abs(b[m]).max() < 1e-6  # nothing for the sun to bounce off onto the ground
    s = O.shadow_map(ms, g, sp)
    assert np.all(s[m] == 1.0)


@pytest.mark.mitsuba
def test_sky_weight_from_rays_cast_once_equals_casting_them_per_sky():
    """The relighter casts the sky weight's rays once and gathers each sky shape over them
    (:func:`ibl_dr.offline.transport.escaped_rays`, :func:`~ibl_dr.offline.transport.gather_hits`):
    the same rays as casting per sky, so the same ``c`` to rounding, for two different shapes."""
    scene = load_scene(ROOT / "scenes" / "courtyard")
    H, W = 32, 64
    ms = O.real_scene(scene)
    g = O.envmap_gbuffer(scene, height=H, width=W, mscene=ms)
    _, far = O.footprint_distance_range(scene, height=H, width=W, mscene=ms)
    alb = {s.name: [0.2 + 0.1 * k, 0.3, 0.4] for k, s in enumerate(scene.surfaces)}
    escaped = O.escaped_rays(ms, g, rays=32)
    gather = O.gather_hits(ms, scene, g, far, rays=8)
    for l in ([0.3, 0.8, -0.52], [-0.6, 0.3, 0.74]):
        l = np.array(l) / np.linalg.norm(l)
        shape, _ = O.normalised_sky(sunsky_sky_map(l, H, W, turbidity=3.0))
        V = O.sky_visibility(ms, g, sky_shape=shape, rays=32)
        np.testing.assert_array_equal(escaped.visibility(shape), V)
        c = O.sky_weight_fast(ms, scene, g, far, alb, sky_shape=shape, rays=8, visibility=V)
        c2 = O.sky_weight_fast(ms, scene, g, far, alb, sky_shape=shape, rays=8, visibility=V,
                               gather=gather)  # fmt: skip
        np.testing.assert_allclose(c2, c, rtol=1e-12, atol=1e-15)
        assert np.ptp(c[~g.sky]) > 0.1  # walls and ground differ: the test compares something
    with pytest.raises(ValueError, match="visibility"):
        O.sky_weight_fast(ms, scene, g, far, alb, sky_shape=shape, rays=8, gather=gather)


@pytest.mark.mitsuba
def test_sky_fit_recovers_turbidity_and_scale():

    H, W = 64, 128
    l = np.array([0.4, 0.6, -0.69])
    l /= np.linalg.norm(l)
    L = 2.5 * sunsky_sky_map(l, H, W, turbidity=4.0)
    sky = np.zeros((H, W), bool)
    sky[: H // 3] = True  # only the upper sky is seen
    fit = fit_sky(L, sky, l)
    assert fit.turbidity == 4.0
    np.testing.assert_allclose(fit.scale, 2.5, rtol=1e-3)
    up = np.arange(H)[:, None] < H // 2 - 2
    full = complete_sky(L, sky, fit)
    np.testing.assert_allclose(
        full[np.broadcast_to(up, (H, W))], L[np.broadcast_to(up, (H, W))], rtol=2e-3
    )


@pytest.mark.mitsuba
def test_inverse_gi_recovers_albedo_of_a_synthetic_capture(tmp_path):
    """A yard with a wall, rendered by Mitsuba under sunsky at 64×128: inverse GI, given the
    true sky and sun, recovers the constant albedos to within the capture's noise."""

    y = yard_capture(tmp_path, spp=1024, passes=2)
    scene, L, g, L_sky, sun = y.scene, y.L, y.g, y.L_sky, y.sun
    H, W = L.shape[:2]
    albedos = np.array([[0.3] * 3, [0.6, 0.4, 0.3], [0.5] * 3, [0.0] * 3])
    truth = albedos[np.maximum(g.surface_id, 0)]
    tar = g.surface_id == 3
    assert tar.sum() > 5
    scored = ~g.sky & ~tar  # relative error is undefined at ρ = 0
    res = inverse_gi(
        scene,
        L,
        g,
        fit_mask=~g.sky,
        rho_init=np.full((H, W, 3), 0.5),
        L_sky=L_sky,
        sun=sun,
        method="ratio",
        spp=64,
        iterations=5,
        truth=truth,
        score_mask=scored,
    )
    err = res.history[-1]["mean_abs_rel_error"]
    assert err < 0.02, res.history
    assert res.history[-1]["mean_abs_rel_error"] < res.history[1]["mean_abs_rel_error"]
    assert res.unseen == ["shed"] and res.surface_mean["shed"] == [0.25, 0.25, 0.25]
    # the black patch comes out black and finite — no division by its ~0 radiance blows up
    # (its border texels also see some ground, so only the interior is 0)
    inner = tar & O.non_edge_mask(np.where(g.sky, -1, g.surface_id))
    assert np.all(np.isfinite(res.rho[tar])) and inner.any() and res.rho[inner].max() < 0.01


def test_sun_command_on_real_hdris():
    for name, visible in (("city", False), ("venice", True), ("apartment", False)):
        r = subprocess.run(
            [
                sys.executable,
                "-m",
                "ibl_dr.cli.main",
                "sun",
                str(ROOT / "tests" / "data" / "hdri" / f"{name}.exr"),
                "--json",
            ],
            capture_output=True,
            text=True,
            timeout=120,
            cwd=ROOT,
        )
        assert r.returncode == 0, r.stderr
        out = json.loads(r.stdout)
        assert out["sun_visible"] is visible, (name, out)
        for k in ("direction", "elevation_deg", "azimuth_deg", "clipped", "irradiance"):
            assert k in out


@pytest.mark.mitsuba
@pytest.mark.gl
@pytest.mark.slow
def test_offline_job_quick_writes_finite_maps_and_caches(tmp_path):

    out = tmp_path / "off"
    rep = run_offline(ROOT / "scenes" / "parking", out, profile="quick", progress=False)
    for key in ("albedo", "sky_weight", "normals", "timings_s", "sun", "sky"):
        assert key in rep
    a = rep["albedo"]
    for k in ("mean_abs_rel_error",):
        assert np.isfinite(a["naive"][k]) and np.isfinite(a["inverse_gi"][k])
    assert a["inverse_gi"]["mean_abs_rel_error"] < a["naive"]["mean_abs_rel_error"]
    assert rep["normals"]["two_pass_mean_angle_deg"] <= 1.0
    assert np.isfinite(rep["sky_weight"]["fast_vs_gt_mean_abs_error"])
    for f in rep["outputs"]:
        if f.endswith(".exr"):
            assert np.all(np.isfinite(read_exr(out / f, negative="keep"))), f
    assert not list(out.glob(".*.tmp"))
    again = run_offline(ROOT / "scenes" / "parking", out, profile="quick", progress=False)
    assert again["cached"] is True and again["cache_key"] == rep["cache_key"]


def test_cache_key_covers_every_file_the_meshes_load(tmp_path):
    """Editing an .stl mesh, a glTF's external .bin buffer (also outside the scene folder) or
    an .obj's material file changes the offline maps' cache key."""
    from ibl_dr.offline.folder import cache_key, scene_files

    shared = tmp_path / "shared"
    shared.mkdir()
    (shared / "car.gltf").write_text(json.dumps({"buffers": [{"uri": "car.bin"}]}))
    (shared / "car.bin").write_bytes(b"\0" * 16)
    root = tmp_path / "scene"
    root.mkdir()
    (root / "post.stl").write_bytes(b"solid a\nendsolid a\n")
    (root / "kiosk.obj").write_text("mtllib kiosk.mtl\nv 0 0 0\n")
    (root / "kiosk.mtl").write_text("newmtl a\n")
    extra = "".join(
        f'[[surfaces]]\nname = "{n}"\nmesh = "{m}"\n'
        for n, m in (("car", "../shared/car.gltf"), ("post", "post.stl"), ("kiosk", "kiosk.obj"))
    )
    scene = open_ground(root, extra)
    names = {p.name for p in scene_files(scene)}
    assert {"car.gltf", "car.bin", "post.stl", "kiosk.obj", "kiosk.mtl", "cap.exr"} <= names
    key = cache_key(scene, "quick")
    for f in (shared / "car.bin", root / "post.stl", root / "kiosk.mtl"):
        before = f.read_bytes()
        f.write_bytes(before + b"\n")
        assert cache_key(scene, "quick") != key, f.name
        f.write_bytes(before)
        assert cache_key(scene, "quick") == key


def test_offline_report_reads_the_current_offline_json(tmp_path):
    """``offline.json`` as written before ``format_version`` (version 1) reads as typed
    sections; a newer format is refused; a missing section is a KeyError naming it."""
    from ibl_dr.offline.folder import FORMAT_VERSION, read_offline, write_offline

    rep = {  # the layout of results/offline/<scene>/offline.json, trimmed
        "scene": "parking",
        "profile": "full",
        "cache_key": "1e536997b28e0a4ae156",
        "sky": {"Pa": [0.11, 0.17, 0.25], "fit_turbidity": 2.5, "fit_scale": [0.98, 0.98, 0.98],
                "fit_log_rms": 0.026, "fit_texels": 53709, "completion_log_rms": 0.0029,
                "source": "measured", "seen_fraction": 0.81},
        "sun": {"model_direction": [0.517, 0.333, 0.788], "model_elevation_deg": 19.46,
                "model_azimuth_deg": 146.7, "detection": {"sun_visible": True},
                "Pd": [1.29, 0.95, 0.53], "Pd_source": "capture sun disc", "clipped": False},
        "albedo": {"naive": {"unreliable_texels": 0, "mean_abs_rel_error": 0.54},
                   "inverse_gi": {"iterations": 8, "surface_mean": {"tarmac": [0.1, 0.1, 0.1]},
                                  "mean_abs_rel_error": 0.012, "history": [{"iteration": 0}]}},
        "sky_weight": {"uniform": {"gt_seconds": 70.4}, "fast_vs_gt_mean_abs_error": 0.004},
        "capture": {"negative_values_repaired": 0, "shape": [256, 512]},
        "outputs": ["albedo_inverse_gi.exr"],
    }  # fmt: skip
    (tmp_path / "offline.json").write_text(json.dumps(rep))
    r = read_offline(tmp_path)
    assert r.format_version == 1 and r.scene == "parking" and r.capture_shape == (256, 512)
    assert r.albedo.surface_mean == rep["albedo"]["inverse_gi"]["surface_mean"]
    np.testing.assert_array_equal(r.sun.l, rep["sun"]["model_direction"])
    assert r.sky.turbidity == rep["sky"]["fit_turbidity"] and r.json == rep
    assert r.albedo.naive_error == 0.54 and len(r.albedo.history) == 1
    assert list(r.sky_weight) == ["uniform"] and r.sun.Pd_source == "capture sun disc"
    written = write_offline(tmp_path, {"scene": "x"})
    assert list(written) == ["format_version", "scene"] and written["format_version"] == 1
    with pytest.raises(KeyError, match="sky"):
        read_offline(tmp_path).require("sky")
    (tmp_path / "offline.json").write_text(json.dumps({"format_version": FORMAT_VERSION + 1}))
    with pytest.raises(ValueError, match="newer"):
        read_offline(tmp_path)


def test_sun_map_cache_recomputes_only_when_the_sun_moved():

    calls = []
    cache = SunMapCache(lambda l: calls.append(l) or len(calls), threshold_deg=0.5)
    a = cache.get(direction_from_angles(30.0, 180.0))
    assert cache.get(direction_from_angles(30.3, 180.2)) == a  # moved ~0.36°
    b = cache.get(direction_from_angles(30.6, 180.0))  # moved 0.6°
    assert b != a and (cache.hits, cache.misses) == (1, 2)
    with pytest.raises(ValueError):
        SunMapCache(lambda l: 0, threshold_deg=-1)


def test_sun_map_cache_takes_maps_made_ahead_only_within_its_threshold():
    """Maps computed ahead (another thread) are what the next miss returns when its sun is
    within the threshold of theirs; a miss elsewhere, or after a failed or refused computation,
    computes its own; one computation at a time (the miss waits for the pending one)."""
    from concurrent.futures import ThreadPoolExecutor

    calls = []

    def compute(l):
        calls.append(l.copy())
        if l[0] > 0.99:
            raise RuntimeError("no maps here")
        return len(calls)

    cache = SunMapCache(compute, threshold_deg=0.5)
    l0, ahead = direction_from_angles(30.0, 180.0), direction_from_angles(30.7, 180.0)
    first = cache.get(l0)
    with ThreadPoolExecutor(1) as pool:
        fut = cache.prefetch(pool.submit, lambda l: ahead if l @ l0 > 1 - 1e-12 else None)
        assert fut is not None and cache.pending
        assert cache.prefetch(pool.submit, lambda l: ahead) is None  # one pending at a time
        assert cache.get(direction_from_angles(30.2, 180.0)) == first  # a hit leaves it pending
        got = cache.get(direction_from_angles(30.6, 180.0))  # 0.1° from the one made ahead
        assert got == fut.result()[1] == 2 and cache.ahead_used == 1 and not cache.pending
        assert cache.l @ ahead > 1 - 1e-12  # the maps' own sun, not the miss's
        # made ahead for a sun the next miss is not near: computed again at the miss
        cache.prefetch(pool.submit, lambda l: direction_from_angles(40.0, 180.0))
        assert cache.get(direction_from_angles(31.5, 180.0)) == 4 and cache.ahead_used == 1
        # a failed computation ahead is dropped; the miss's own error is the one raised
        cache.prefetch(pool.submit, lambda l: np.array([1.0, 0.0, 0.0]))
        with pytest.raises(RuntimeError, match="no maps"):
            cache.get(np.array([1.0, 0.01, 0.0]))
        assert cache.prefetch(lambda fn: None, lambda l: ahead) is None  # a closed worker
        assert cache.get(direction_from_angles(33.0, 180.0)) == 7 and not cache.pending
    assert len(calls) == 7


def test_sun_map_cache_not_waiting_keeps_the_last_maps_until_those_ahead_are_ready():
    """``wait=False`` (a live camera): a miss while the maps ahead are still being made returns
    the last maps at once (counted in ``late``, the cached sun kept); once they are made the
    next miss takes them; with nothing pending, or no maps yet, the miss computes its own."""
    import threading
    from concurrent.futures import ThreadPoolExecutor

    gate = threading.Event()
    calls = []

    def compute(l):
        calls.append(l.copy())
        if len(calls) == 2:  # the one made ahead: held until released
            assert gate.wait(10)
        return len(calls)

    cache = SunMapCache(compute, threshold_deg=0.5, wait=False)
    l0, ahead = direction_from_angles(30.0, 180.0), direction_from_angles(30.7, 180.0)
    assert cache.get(l0) == 1  # no maps yet: computed, whatever wait says
    with ThreadPoolExecutor(1) as pool:
        fut = cache.prefetch(pool.submit, lambda l: ahead)
        assert cache.making_ahead
        assert cache.get(ahead) == 1 and cache.late == 1  # not waiting: the last maps
        assert cache.l @ l0 > 1 - 1e-12
        gate.set()
        fut.result()
        assert cache.get(ahead) == 2 and cache.ahead_used == 1 and cache.late == 1
        assert cache.get(direction_from_angles(32.0, 180.0)) == 3  # nothing pending: computed
    waiting = SunMapCache(lambda l: 0, threshold_deg=0.5)
    assert waiting.wait and waiting.late == 0


def test_sun_beyond_is_the_first_frame_past_the_threshold():
    """The predicted sun of the next miss is the first frame time, at the cadence, whose solar
    position is past the threshold from the cached direction (checked against each frame)."""
    site = Site(latitude_deg=55.7, longitude_deg=12.6, timezone="Europe/Copenhagen")
    start, step = pd.Timestamp("2026-06-21T10:00:00Z"), pd.Timedelta(seconds=7)
    l = sun_position(site, start).direction
    s = sun_beyond(site, start, step, l, 0.5)
    m = round((s.time_utc - start) / step)
    assert m >= 2 and s.time_utc == start + m * step
    ang = [np.degrees(np.arccos(np.clip(sun_position(site, start + k * step).direction @ l, -1, 1)))
           for k in (m - 1, m)]  # fmt: skip
    assert ang[0] <= 0.5 < ang[1]
    np.testing.assert_array_equal(s.direction, sun_position(site, start + m * step).direction)
    assert sun_beyond(site, start, step, l, 45.0, max_frames=10) is None  # not within 70 s
    dusk = sun_position(site, "2026-06-21T19:40:00Z")  # 0.9° up; set (true elevation) by 19:50
    assert dusk.above_horizon
    assert sun_beyond(site, dusk.time_utc, pd.Timedelta(minutes=5), dusk.direction, 2.0) is None


def test_look_ahead_predicts_only_at_a_steady_cadence():
    """Maps are made ahead only for frames at a steady cadence with the sun up: scattered
    times (an evaluation's states) or a repeated time make no prediction; the prediction is the
    first frame past the threshold at that cadence."""
    from ibl_dr.augment.lookahead import LookAhead

    site = Site(latitude_deg=55.7, longitude_deg=12.6, timezone="Europe/Copenhagen")
    t0 = pd.Timestamp("2026-06-21T10:00:00Z")
    la = LookAhead(site)
    try:
        at = [sun_position(site, t0 + pd.Timedelta(seconds=s)) for s in (0, 10, 25, 40, 40, 55)]
        assert [la.observe(s) for s in at] == [False, False, False, True, True, True]
        guess = la.beyond(0.5)(at[-1].direction)
        s = sun_beyond(site, at[-1].time_utc, pd.Timedelta(seconds=15), at[-1].direction, 0.5)
        np.testing.assert_array_equal(guess, s.direction)
        assert la.beyond(0.5)(None) is None
        la.wait()
    finally:
        la.close()
    assert la.submit(print) is None and not la.observe(at[-1])


@pytest.mark.mitsuba
def test_capture_position_inside_geometry_is_an_error(tmp_path):

    extra = """
[[surfaces]]
name = "shed"
primitive = { type = "box", center_m = [0.0, 1.5, 0.0], size_m = [3.0, 3.0, 3.0] }
"""
    scene = open_ground(tmp_path, extra)
    with pytest.raises(ValueError, match=r"capture\.position_m .* inside the model"):
        O.envmap_gbuffer(scene, height=32, width=64)


@pytest.mark.mitsuba
@pytest.mark.parametrize("bottom", [True, False])
def test_camera_eye_inside_geometry_is_an_error(tmp_path, bottom):
    """A closed box, and one open at the bottom (whose floor, the ground, is seen from the
    front): both enclose the eye."""

    box = 'type = "box", center_m = [2.0, 1.5, 2.0], size_m = [2.0, 3.0, 2.0]'
    extra = f"""
[[surfaces]]
name = "shed"
primitive = {{ {box}, bottom = {str(bottom).lower()} }}
"""
    scene = open_ground(tmp_path, extra)
    eye = scene.camera.world_from_camera[:3, 3]
    assert abs(eye[0] - 2) < 1 and abs(eye[2] - 2) < 1 and 0 < eye[1] < 3, eye
    with pytest.raises(ValueError, match=r"\[camera\]'s eye .* inside the model"):
        O.camera_gbuffer(scene)
    O.envmap_gbuffer(scene, height=32, width=64)  # the capture point is outside the shed
