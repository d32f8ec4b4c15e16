"""Tests for ibl_dr.offline.capture_sun: finding, measuring and removing the sun in equirect HDRIs.

Real captures (tests/data/hdri, the embedded scenes) and synthetic maps: a smooth sky plus a
limb-darkened disc of known radiance and radius, averaged over each texel's footprint, so its
irradiance and direction are known exactly. The "brightest region" of a real capture is
computed here, independently of the module: the luminance-weighted mean direction of the texels
≥ 50 % of the maximum luminance within a cap around the maximum."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from scipy.integrate import quad

from ibl_dr.core.conventions import pixel_directions, pixel_solid_angles, row_theta_bounds
from ibl_dr.core.envmap import irradiance
from ibl_dr.core.exr import read_exr
from ibl_dr.offline.capture_sun import detect_sun, detect_sun_file, sun_command
from ibl_dr.offline.sun_removal import remove_sun
from ibl_dr.scene.spec import load_scene
from ibl_dr.scene.sun import direction_from_angles, sun_position

ROOT = Path(__file__).resolve().parents[1]
HDRI = ROOT / "tests" / "data" / "hdri"
LUMA = np.array([0.2126, 0.7152, 0.0722])

SUN_RGB = np.array([1.0, 0.9, 0.75])  # a beam is redder than its sky
SKY_RGB = np.array([0.45, 0.65, 1.0])
LIMB_U = 0.6  # visible-light limb darkening, I(μ) = 1 − u (1 − μ)


def angle_deg(a, b) -> float:
    a = np.asarray(a, float)
    b = np.asarray(b, float)
    c = float(a @ b) / (np.linalg.norm(a) * np.linalg.norm(b))
    return math.degrees(math.acos(min(1.0, max(-1.0, c))))


def texel_deg(H: int) -> float:
    return 180.0 / (H - 1)


# ------------------------------------------------------------------------------ synthetic maps


def sky_map(H: int, W: int, ground: float = 0.04) -> np.ndarray:
    """Smooth bluish sky brightening toward the horizon, dark ground (up/down ratio ≫ 1.5)."""
    y = pixel_directions(H, W)[..., 1]
    sky = (0.25 + 0.75 * (1 - np.clip(y, 0, 1)) ** 2)[..., None] * SKY_RGB
    return np.where((y >= 0)[..., None], sky, ground * np.array([1.0, 0.9, 0.8]))


def disc_profile(rho, R: float, u: float = LIMB_U):
    x = np.clip(np.asarray(rho) / R, 0, 1)
    return np.where(np.asarray(rho) <= R, 1 - u * (1 - np.sqrt(1 - x * x)), 0.0)


def disc_energy(R: float, u: float = LIMB_U) -> float:
    """∫ profile dΩ over a cap of angular radius R (sr per unit centre radiance)."""
    f = lambda r: float(disc_profile(r, R, u)) * math.sin(r)  # noqa: E731
    return 2 * math.pi * quad(f, 0, R, limit=200)[0]


def add_disc(L, c, R, I0, rgb=SUN_RGB, u=LIMB_U) -> np.ndarray:
    """``L`` plus a disc (angular radius ``R`` rad, centre radiance ``I0·rgb``) averaged over
    every texel's footprint (its latitude band × 1/W of longitude, n×n samples uniform in
    solid angle, ≥ 40 samples across the disc): Σ L ΔΩ of the disc equals its exact energy to
    ~0.1 %."""
    H, W, _ = L.shape
    d = pixel_directions(H, W)
    step = math.pi / (H - 1)
    n = int(np.clip(math.ceil(40 * step / (2 * R)), 16, 128))
    near = np.arccos(np.clip(d @ c, -1, 1)) <= R + 2.5 * step
    lo, hi = row_theta_bounds(H)
    out = np.array(L, dtype=np.float64, copy=True)
    t = (np.arange(n) + 0.5) / n
    for i, j in zip(*np.nonzero(near), strict=True):
        ct = np.cos(lo[i]) + (np.cos(hi[i]) - np.cos(lo[i])) * t
        CT, PH = np.meshgrid(ct, 2 * math.pi * (j + t) / W, indexing="ij")
        ST = np.sqrt(np.maximum(1 - CT**2, 0))
        dd = np.stack([ST * np.sin(PH), CT, -ST * np.cos(PH)], -1)
        out[i, j] += I0 * disc_profile(np.arccos(np.clip(dd @ c, -1, 1)), R, u).mean() * rgb
    return out


def sunny(H=256, W=512, el=37.3, az=123.4, R_deg=0.27, I0=1e4):
    c = direction_from_angles(el, az)
    R = math.radians(R_deg)
    return add_disc(sky_map(H, W), c, R, I0), c, I0 * disc_energy(R) * SUN_RGB


# ------------------------------------------------------------------------------ real captures


@pytest.fixture(scope="module")
def real():
    return {p.stem: detect_sun_file(p) for p in sorted(HDRI.glob("*.exr"))}


def brightest_region_centroid(L: np.ndarray, window_deg: float) -> np.ndarray:
    """Luminance-weighted mean direction of the texels ≥ 50 % of the map's maximum luminance
    within ``window_deg`` of that maximum (independent of ibl_dr.offline.capture_sun)."""
    H, W, _ = L.shape
    Y = L @ LUMA
    i, j = np.unravel_index(np.argmax(Y), Y.shape)
    d = pixel_directions(H, W)
    dO = pixel_solid_angles(H, W)
    near = np.degrees(np.arccos(np.clip(d @ d[i, j], -1, 1))) <= window_deg
    m = near & (Y >= 0.5 * Y[i, j])
    v = ((Y[m] * dO[m])[:, None] * d[m]).sum(axis=0)
    return v / np.linalg.norm(v)


def test_repaired_counts_match_the_data_readme(real):
    assert {k: v.repaired_negatives for k, v in real.items()} == {
        "apartment": 17,
        "city": 342,
        "park": 234,
        "venice": 446,
    }


def test_park_clipped_sun_is_found_and_flagged(real):
    det = real["park"]
    assert det.sun_visible and det.kind == "disc" and det.is_outdoor
    assert det.clipped and det.irradiance is None
    assert any("channel-inconsistent" in e for e in det.clipping_evidence)
    assert 5.0 < det.elevation_deg < 15.0
    assert det.direct_to_diffuse >= 0.05


def test_venice_low_sun_behind_haze_is_found(real):
    det = real["venice"]
    assert det.sun_visible and det.kind == "aureole" and det.is_outdoor
    assert 0.0 < det.elevation_deg < 25.0
    assert not det.clipped and det.irradiance is not None


@pytest.mark.parametrize("name", ["park", "venice"])
@pytest.mark.parametrize("window_deg", [3.0, 4.0, 5.0, 6.0])
def test_direction_agrees_with_brightest_region_centroid(real, name, window_deg):
    L = read_exr(HDRI / f"{name}.exr", negative="repair").astype(np.float64)
    ref = brightest_region_centroid(L, window_deg)
    assert angle_deg(real[name].direction, ref) <= 1.0


def test_city_overcast_has_no_sun(real):
    det = real["city"]
    assert not det.sun_visible and det.kind == "none" and det.is_outdoor
    assert det.direction is None and det.irradiance is None and det.elevation_deg is None
    assert det.direct_to_diffuse < 0.05  # the faint spot in the clouds gives no beam


def test_apartment_indoor_is_not_a_sunny_scene(real):
    det = real["apartment"]
    assert not det.sun_visible and not det.is_outdoor and det.scene_kind == "indoor"
    assert det.up_down_ratio < 1.5


def test_json_has_the_keys_and_is_strict_json(real):
    for det in real.values():
        j = json.loads(json.dumps(det.to_json(), allow_nan=False))
        for k in ("sun_visible", "direction", "elevation_deg", "azimuth_deg", "clipped"):
            assert k in j
        assert "irradiance" in j
        if det.sun_visible:
            assert len(j["direction"]) == 3
            assert abs(np.linalg.norm(j["direction"]) - 1) < 1e-9


@pytest.mark.parametrize("name", ["courtyard", "parking", "plaza"])
def test_synthetic_capture_direction_within_one_texel_of_true_sun(name):
    """The embedded captures' suns (Hosek–Wilkie's; the plaza's: a disc under a real sky) are
    found within a texel of the solar model, unclipped, with the irradiance they were given:
    the plaza's disc to 1 % (the sky behind it adds a little)."""
    scene = load_scene(ROOT / "scenes" / name / "scene.toml")
    truth = sun_position(scene.site, scene.capture.time).direction
    det = detect_sun_file(scene.capture.file)
    H = det.shape[0]
    assert det.sun_visible and det.kind == "disc" and not det.clipped
    assert angle_deg(det.direction, truth) <= texel_deg(H)
    assert det.direct_to_diffuse > 1.0  # a clear sun
    assert det.irradiance is not None and min(det.irradiance) > 0
    if scene.capture.truth.get("sky") == "hdri":
        np.testing.assert_allclose(det.irradiance, scene.capture.truth["sun_irradiance"], rtol=0.01)


# ------------------------------------------------------------------------------ synthetic discs


@pytest.mark.parametrize(
    ("el", "az"),
    [(37.3, 123.4), (25.0, 359.95), (88.5, 200.0), (3.0, 250.0)],
    ids=["generic", "seam", "near-zenith", "low"],
)
def test_wide_disc_irradiance_direction_and_radius(el, az):
    L, c, E = sunny(el=el, az=az, R_deg=2.0, I0=100.0)
    det = detect_sun(L)
    assert det.sun_visible and det.kind == "disc" and not det.clipped
    np.testing.assert_allclose(det.irradiance, E, rtol=0.02)
    assert angle_deg(det.direction, c) <= 0.1 * texel_deg(256)
    assert 0.85 * 2.0 <= det.angular_radius_deg <= 1.1 * 2.0


def test_wide_disc_across_the_seam_spans_both_edges():
    L, c, _ = sunny(el=20.0, az=0.05, R_deg=2.0, I0=100.0)
    lit = (L - sky_map(256, 512)).max(axis=2) > 1.0
    assert lit[:, 0].any() and lit[:, -1].any()
    det = detect_sun(L)
    assert angle_deg(det.direction, c) <= 0.1 * texel_deg(256)


@pytest.mark.parametrize(("el", "az"), [(37.3, 123.4), (60.0, 0.01), (89.7, 10.0), (2.0, 250.0)])
def test_solar_size_disc_irradiance_and_direction(el, az):
    """A 0.27° disc is smaller than a 0.71° texel: box sampling hides where inside a texel it
    sits (up to (1 − 2R/texel)/2 ≈ 0.12 texel per axis), so 0.25 texel is the bound here."""
    L, c, E = sunny(el=el, az=az)
    det = detect_sun(L)
    assert det.sun_visible and det.kind == "disc" and not det.clipped
    np.testing.assert_allclose(det.irradiance, E, rtol=0.02)
    assert angle_deg(det.direction, c) <= 0.25 * texel_deg(256)


def test_clipped_wide_disc_is_flagged():
    L, c, _ = sunny(R_deg=2.0, I0=100.0)
    top = L.max()
    det = detect_sun(np.minimum(L, 0.5 * top))  # sensor saturating all channels
    assert det.sun_visible and det.clipped and det.irradiance is None
    assert any("flat top" in e for e in det.clipping_evidence)
    assert angle_deg(det.direction, c) <= 0.1 * texel_deg(256)
    Lg = L.copy()
    Lg[..., 1] = np.minimum(Lg[..., 1], 0.3 * top)  # green saturates first (magenta core)
    det = detect_sun(Lg)
    assert det.clipped and det.irradiance is None


def test_clipped_solar_size_disc_is_flagged():
    """An over-exposed sun saturates its disc and the lens glare around it (here a 1° Gaussian
    holding 10 % of the energy): a flat top several texels wide."""
    L, c, E = sunny(el=41.0, az=77.0)
    ang = np.arccos(np.clip(pixel_directions(256, 512) @ c, -1, 1))
    glare = np.exp(-0.5 * (ang / math.radians(1.0)) ** 2)
    glare *= 0.1 * float(E @ LUMA) / float((glare * pixel_solid_angles(256, 512)).sum())
    L = L + glare[..., None] * SUN_RGB
    det = detect_sun(np.minimum(L, 10.0))  # saturates at ~15× the sky
    assert det.sun_visible and det.kind == "disc" and det.clipped and det.irradiance is None
    assert any("flat top" in e for e in det.clipping_evidence)
    assert angle_deg(det.direction, c) <= 0.5 * texel_deg(256)
    assert not detect_sun(L).clipped  # the same sun unsaturated


def test_blue_only_core_like_park_is_flagged():
    """park.exr's DWAB-damaged sun: red and green gone around it, blue enormous."""
    L, c, _ = sunny(el=12.0, az=216.0)
    near = np.degrees(np.arccos(np.clip(pixel_directions(256, 512) @ c, -1, 1))) < 1.5
    L[near, 0] = 0.0
    L[near, 1] = 0.0
    det = detect_sun(L)
    assert det.sun_visible and det.clipped and det.irradiance is None
    assert any("channel-inconsistent" in e for e in det.clipping_evidence)
    assert angle_deg(det.direction, c) <= texel_deg(256)


def test_moon_in_a_daylight_sky_is_not_a_sun():
    _, c, E_sun = sunny()
    R = math.radians(0.26)
    moon = 1e-6 * float(E_sun @ LUMA) / disc_energy(R, 0.0)
    det = detect_sun(add_disc(sky_map(256, 512), c, R, moon, rgb=np.ones(3), u=0.0))
    assert not det.sun_visible and det.direction is None


def test_small_bright_lamp_in_the_sky_is_too_weak():
    c = direction_from_angles(30.0, 40.0)
    L = add_disc(sky_map(256, 512), c, math.radians(0.3), 50.0, rgb=np.array([1, 0.8, 0.5]))
    det = detect_sun(L)
    assert det.peak_to_sky_contrast > 10  # clearly a bright point ...
    assert not det.sun_visible and det.direct_to_diffuse < 0.05  # ... without a sun's energy
    assert "too weak" in det.reason


@pytest.mark.parametrize("el", [-10.0, -1.2])
def test_sun_like_source_below_the_horizon_is_not_the_sun(el):
    c = direction_from_angles(el, 200.0)
    det = detect_sun(add_disc(sky_map(256, 512), c, math.radians(0.27), 1e4, u=0.0))
    assert not det.sun_visible
    assert "below the horizon" in det.reason


def test_sun_behind_thin_cloud_gives_its_direction():
    H, W = 256, 512
    c = direction_from_angles(37.3, 123.4)
    d = pixel_directions(H, W)
    ang = np.degrees(np.arccos(np.clip(d @ c, -1, 1)))
    aureole = (4.0 * np.exp(-0.5 * (ang / 4.0) ** 2) * (d[..., 1] > 0))[..., None]
    sky = sky_map(H, W) + aureole * np.array([1.0, 0.95, 0.9])
    for L in (add_disc(sky, c, math.radians(0.27), 100.0), sky):  # dimmed disc / no disc
        det = detect_sun(L)
        assert det.sun_visible and det.kind == "aureole"
        assert angle_deg(det.direction, c) <= texel_deg(H)


def test_sun_through_foliage():
    L, c, _ = sunny(R_deg=2.0, I0=100.0)
    sky = sky_map(256, 512)
    ang = np.degrees(np.arccos(np.clip(pixel_directions(256, 512) @ c, -1, 1)))
    leaves = (np.random.default_rng(3).random(ang.shape) < 0.5) & (ang < 15)
    L[leaves] = 0.02
    visible = ((L - sky) * (~leaves)[..., None] * pixel_solid_angles(256, 512)[..., None]).sum(
        axis=(0, 1)
    )
    det = detect_sun(L)
    assert det.sun_visible and not det.clipped
    assert angle_deg(det.direction, c) <= 0.5
    np.testing.assert_allclose(det.irradiance, visible, rtol=0.05)


def test_indoor_lamp_rejected_unless_the_caller_says_outdoor():
    H, W = 256, 512
    room = np.full((H, W, 3), 0.5) * np.array([1.0, 0.95, 0.85])
    c = direction_from_angles(40.0, 10.0)
    L = add_disc(room, c, math.radians(0.5), 800.0, rgb=np.array([1.0, 0.8, 0.6]), u=0.0)
    det = detect_sun(L)
    assert not det.is_outdoor and 0.05 < det.direct_to_diffuse < 1.0
    assert not det.sun_visible and "indoor" in det.reason
    assert detect_sun(L, outdoor=True).sun_visible


def test_clear_sun_over_snow_is_kept_although_the_scene_looks_indoor():
    L, c, _ = sunny(el=30.0, az=180.0, I0=3e4)
    below = pixel_directions(256, 512)[..., 1] < 0
    L[below] = 0.8  # bright snow: up/down ratio < 1.5
    det = detect_sun(L)
    assert not det.is_outdoor and det.direct_to_diffuse >= 1.0
    assert det.sun_visible and angle_deg(det.direction, c) <= texel_deg(256)


def test_cie_overcast_constant_and_black_maps_have_no_sun():
    H, W = 128, 256
    y = pixel_directions(H, W)[..., 1]
    overcast = np.where((y >= 0)[..., None], ((1 + 2 * np.clip(y, 0, 1)) / 3)[..., None], 0.1)
    for L in (overcast * np.ones(3), np.ones((H, W, 3)), np.zeros((H, W, 3))):
        det = detect_sun(L)
        assert not det.sun_visible
        json.dumps(det.to_json(), allow_nan=False)


@pytest.mark.parametrize("shape", [(2, 4), (8, 16), (32, 64)])
def test_coarse_maps_do_not_crash(shape):
    L, c, _ = sunny(H=shape[0], W=shape[1], R_deg=5.0, I0=100.0)
    det = detect_sun(L)
    json.dumps(det.to_json(), allow_nan=False)
    if shape[0] < 32:
        assert not det.sun_visible and "too coarse" in det.reason
    else:
        assert det.sun_visible and angle_deg(det.direction, c) <= texel_deg(shape[0])


def test_bad_input_raises_with_the_shape():
    with pytest.raises(ValueError, match=r"\(10, 10\)"):
        detect_sun(np.ones((10, 10, 3)))
    with pytest.raises(ValueError, match=r"\(8, 16\)"):
        detect_sun(np.ones((8, 16)))
    bad = np.ones((8, 16, 3))
    bad[2, 3, 1] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        detect_sun(bad)


# ------------------------------------------------------------------------------ remove_sun


@pytest.mark.parametrize("R_deg", [0.27, 2.0])
def test_remove_sun_restores_the_sky(R_deg):
    L, c, _ = sunny(R_deg=R_deg, I0=1e4 if R_deg < 1 else 100.0)
    sky = sky_map(256, 512)
    det = detect_sun(L)
    S = remove_sun(L, det)
    region = np.degrees(np.arccos(np.clip(pixel_directions(256, 512) @ c, -1, 1))) <= (
        det.region_radius_deg + 0.1
    )
    changed = np.any(S != L.astype(np.float32), axis=2)
    assert not (changed & ~region).any()  # only the sun region changes
    assert np.isfinite(S).all() and S.min() >= 0
    np.testing.assert_allclose(S[region], sky[region], rtol=0.01)
    n = np.array([[0.0, 1.0, 0.0], c, [1.0, 0.0, 0.0]])
    np.testing.assert_allclose(irradiance(S, n), irradiance(sky, n), rtol=1e-3)
    assert detect_sun(S).kind != "disc"


@pytest.mark.parametrize("negative", ["keep", "repair"])
def test_remove_sun_on_park_leaves_no_negatives_in_the_region(negative):
    L = read_exr(HDRI / "park.exr", negative=negative)
    det = detect_sun(L)
    S = remove_sun(L, det)
    changed = np.any(S != L, axis=2)
    assert changed.sum() <= det.region_pixels
    assert np.isfinite(S).all() and S[changed].min() >= 0
    assert S.max() < 100  # the 11800 blue texels are gone
    assert (S[~changed] == L[~changed]).all()


def test_remove_sun_without_a_sun_and_with_a_wrong_shape():
    L = np.ones((64, 128, 3))
    det = detect_sun(L)
    np.testing.assert_array_equal(remove_sun(L, det), L)
    Ls, _, _ = sunny(H=64, W=128, R_deg=2.0, I0=100.0)
    with pytest.raises(ValueError, match="differs"):
        remove_sun(np.ones((32, 64, 3)), detect_sun(Ls))


# ------------------------------------------------------------------------------ files and CLI


def test_detect_sun_file_missing_file_names_it(tmp_path):
    with pytest.raises(ValueError, match=r"nope\.exr"):
        detect_sun_file(tmp_path / "nope.exr")


def test_sun_command_prints_json_and_summary(capsys):
    assert sun_command(str(HDRI / "park.exr"), True) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["sun_visible"] is True and out["clipped"] is True and out["irradiance"] is None
    assert sun_command(str(HDRI / "city.exr"), False) == 0
    text = capsys.readouterr().out
    assert "sun visible: no" in text and "city.exr" in text


# ------------------------------------------------------------------------------ properties


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    el=st.floats(min_value=1.0, max_value=90.0),
    az=st.floats(min_value=0.0, max_value=360.0, exclude_max=True),
    scale=st.floats(min_value=1e-3, max_value=1e3),
)
@example(el=89.95, az=0.0, scale=1.0)
@example(el=87.0, az=300.0, scale=1.0)
@example(el=30.0, az=0.001, scale=1.0)
@example(el=30.0, az=359.999, scale=1.0)
@example(el=1.0, az=90.0, scale=1.0)
@example(el=35.365892684308314, az=42.169921875, scale=163.0)  # peak 65496: near half max, float
def test_random_sun_directions(el, az, scale):
    H, W = 128, 256
    L, c, E = sunny(H=H, W=W, el=el, az=az)
    det = detect_sun(L * scale)  # units do not matter: only ratios decide
    assert det.sun_visible and det.kind == "disc"
    assert np.all(np.isfinite(det.direction))
    assert angle_deg(det.direction, c) <= texel_deg(H)
    assert det.irradiance is not None
    np.testing.assert_allclose(det.irradiance, scale * E, rtol=0.02)
    json.dumps(det.to_json(), allow_nan=False)


@settings(max_examples=20, deadline=None)
@given(value=st.floats(min_value=0.0, max_value=1e6), height=st.sampled_from([2, 8, 32, 64]))
def test_constant_maps_have_no_sun(value, height):
    det = detect_sun(np.full((height, 2 * height, 3), value))
    assert not det.sun_visible and det.direction is None and det.irradiance is None
    json.dumps(det.to_json(), allow_nan=False)
