"""Sky sources of the test world (ibl_dr.evaluate.skies): the CIE sky's defining ratios, a real HDR
sky's frame, truths and sun disc against Mitsuba, the clipped sun's documented model, and the sky
carried from the capture's sun (ibl_dr.offline.sky.SkyShapeSource)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from ibl_dr.core.conventions import pixel_directions
from ibl_dr.core.envmap import irradiance, rotate_azimuth
from ibl_dr.evaluate import skies as S
from ibl_dr.lighting import relight as RL
from ibl_dr.mitsuba import wrappers as R
from ibl_dr.offline.cie import cie_relative_luminance, cie_sky_map
from ibl_dr.offline.sky import (
    SkyShapeSource,
    complete_sky,
    fit_sky,
    horizontal_sky_irradiance,
    sunsky_sky_map,
)
from ibl_dr.scene.spec import load_scene
from ibl_dr.scene.sun import direction_from_angles, sun_position
from ibl_dr.scene.weather import direct_to_diffuse

ROOT = Path(__file__).resolve().parents[1]
PLAZA = ROOT / "scenes" / "plaza"
PARK = PLAZA / "sky" / "park.exr"


# --------------------------------------------------------------------------- CIE sky


def test_cie_overcast_is_three_times_brighter_at_the_zenith_than_at_the_horizon():
    """Type 1 (the CIE standard overcast sky, Moon & Spencer 1942): L(horizon)/L(zenith) =
    1/(1 + 4e^−0.7) ≈ 1/3, azimuthally uniform; type 5 is uniform everywhere."""
    l = direction_from_angles(30.0, 200.0)
    horizon = np.array([[np.cos(np.radians(0.01)), np.sin(np.radians(0.01)), 0.0]])
    zenith = np.array([[0.0, 1.0, 0.0]])
    r = cie_relative_luminance(horizon, l, 1)[0] / cie_relative_luminance(zenith, l, 1)[0]
    assert r == pytest.approx(1 / (1 + 4 * np.exp(-0.7)), rel=1e-3)
    d = pixel_directions(32, 64)
    up = d[..., 1] > 0
    rel1 = cie_relative_luminance(d, l, 1)
    ring = rel1[10]  # one row: every azimuth equal
    np.testing.assert_allclose(ring, ring[0], rtol=1e-12)
    np.testing.assert_allclose(cie_relative_luminance(d, l, 5)[up], 1.0, rtol=1e-12)
    assert np.all(cie_relative_luminance(d, l, 12)[~up] == 0)


def test_cie_clear_sky_peaks_at_the_sun_and_is_symmetric_about_its_vertical_plane():
    l = direction_from_angles(35.0, 90.0)  # sun in the east: mirror plane z = 0
    d = pixel_directions(64, 128)
    rel = cie_relative_luminance(d, l, 12)
    i, j = np.unravel_index(np.argmax(rel), rel.shape)
    assert np.degrees(np.arccos(d[i, j] @ l)) < 4.0
    mirrored = d * np.array([1.0, 1.0, -1.0])
    np.testing.assert_allclose(rel, cie_relative_luminance(mirrored, l, 12), rtol=1e-9)


def test_cie_sky_map_has_the_asked_horizontal_irradiance():

    Pa = (0.3, 0.4, 0.6)
    L = cie_sky_map(7, direction_from_angles(20.0, 240.0), Pa, height=64)
    np.testing.assert_allclose(horizontal_sky_irradiance(L), Pa, rtol=1e-12)
    with pytest.raises(ValueError, match="1…15"):
        S.CieSky(16, (0.0, 1.0, 0.0), Pa)


# --------------------------------------------------------------------------- HDR sky


def test_hdri_sky_map_takes_out_the_sun_and_the_ground():
    m = S.hdri_sky_map(PARK)
    H, W, _ = m.sky.shape
    d = pixel_directions(H, W)
    assert np.all(m.sky[d[..., 1] <= 0] == 0) and np.all(m.sky >= 0)
    assert m.detection.sun_visible and m.detection.clipped  # park.exr's sun is clipped
    # nothing left of the disc: the brightest texel near the sun is within the sky's range
    near = d @ np.asarray(m.detection.direction) > np.cos(np.radians(4.0))
    assert m.sky[near].max() < 0.05 * np.max(m.detection.peak_radiance)
    assert m.repaired_negatives > 0
    with pytest.raises(FileNotFoundError, match="no such HDR sky file"):
        S.hdri_sky_map(PLAZA / "sky" / "missing.exr")


def test_rotate_azimuth_moves_a_direction_clockwise_and_keeps_irradiance():
    L = np.zeros((32, 64, 3))
    L[10, 5] = 1.0
    R = rotate_azimuth(L, 90.0)  # 16 columns
    assert R[10, 21, 0] == 1.0
    half = rotate_azimuth(L, 360.0 / 128)  # half a column: split between two
    np.testing.assert_allclose(half[10, 5:7, 0], [0.5, 0.5])
    n = np.array([[0.0, 1.0, 0.0], [0.6, 0.8, 0.0]])
    Lr = np.random.default_rng(0).random((32, 64, 3))
    E0 = irradiance(Lr, n[:1])
    np.testing.assert_allclose(irradiance(rotate_azimuth(Lr, 37.3), n[:1]), E0, rtol=1e-12)


@pytest.mark.mitsuba
def test_hdri_sky_in_mitsuba_is_the_rotated_map_and_its_truths_hold():
    """Mitsuba's envmap with the sky's ``to_world`` returns the map turned by ``heading_deg``
    (whole columns: exact); its horizontal irradiance is ``lighting()["Pa"]`` and a tilted
    normal's is our quadrature of the turned map (so the turn is right); the sun disc alone
    gives ``Pd`` at normal incidence and ``Pd·(n·l)`` on a tilted surface."""
    import drjit as dr

    mi = R.mi()
    m = S.hdri_sky_map(PARK)
    H, W, _ = m.sky.shape
    heading = 36 * 360.0 / W
    l = direction_from_angles(20.0, 120.0)
    st = S.HdriSky(str(PARK), heading, tuple(l), (3.0, 2.0, 1.0))
    sky = mi.load_dict({"type": "scene", **st.emitter(sun=False)})
    d = pixel_directions(H, W).reshape(-1, 3)
    si = dr.zeros(mi.SurfaceInteraction3f, d.shape[0])
    si.wi = R.vector3f(-d)
    ev = R.to_numpy(sky.environment().eval(si)).reshape(H, W, 3)
    turned = st.sky_map()
    assert np.abs(ev - turned).max() <= 1e-3 * turned.max()
    n = np.array([[0.0, 1.0, 0.0], [0.7, 0.5, -0.5]])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    E, se = R.emitter_irradiance(sky, np.zeros((2, 3)), n, n_samples=1 << 18,
                                 test_visibility=False)  # fmt: skip
    np.testing.assert_allclose(E[0], st.lighting()["Pa"], atol=4 * se[0].max(), rtol=2e-3)
    np.testing.assert_allclose(E[1], irradiance(turned, n[1:])[0], atol=4 * se[1].max(), rtol=2e-3)
    sun = mi.load_dict({"type": "scene", **st.emitter(sky=False)})
    tilt = np.array([l, [0.0, 1.0, 0.0]])
    E, _ = R.emitter_irradiance(sun, np.zeros((2, 3)), tilt, n_samples=1 << 12,
                                test_visibility=False)  # fmt: skip
    np.testing.assert_allclose(E[0], [3.0, 2.0, 1.0], rtol=1e-4)
    np.testing.assert_allclose(E[1], np.array([3.0, 2.0, 1.0]) * l[1], rtol=2e-3)


def test_sky_state_of_a_scene_turns_the_map_with_the_sun_and_names_missing_keys():

    scene = load_scene(PLAZA)
    l0 = sun_position(scene.site, scene.capture.time)
    st = S.sky_state(scene, l0.direction)
    assert isinstance(st, S.HdriSky) and st.heading_deg == pytest.approx(
        scene.capture.truth["heading_deg"]
    )
    later = sun_position(scene.site, "2026-03-20T16:10:00")
    moved = S.sky_state(scene, later.direction, sun_scale=0.35, sky_scale=1.1)
    assert (moved.heading_deg - st.heading_deg) % 360 == pytest.approx(
        (later.azimuth_deg - l0.azimuth_deg) % 360, abs=1e-9
    )
    assert moved.lighting()["Pd"] == pytest.approx(0.35 * np.asarray(st.sun_irradiance))
    assert moved.key() != st.key()
    overcast = {"sky": "hdri", "file": "sky/city.exr", "heading_deg": 0.0}
    oc = S.sky_state(scene, later.direction, sun_scale=0.0, sky=overcast)
    assert oc.heading_deg == 0.0 and not oc.emitter(sky=False)  # no sun, never turned
    bad = dataclasses.replace(
        scene, capture=dataclasses.replace(scene.capture, truth={"sky": "hdri"})
    )
    with pytest.raises(ValueError, match=r"capture\.truth\.file: missing"):
        S.sky_state(bad, l0.direction)
    bad = dataclasses.replace(
        scene, capture=dataclasses.replace(scene.capture, truth={"sky": "clouds"})
    )
    with pytest.raises(ValueError, match=r"capture\.truth\.sky: expected one of"):
        S.sky_state(bad, l0.direction)


@pytest.mark.mitsuba
def test_the_plazas_clipped_sun_is_the_documented_model():
    """scene.toml's ``sun_irradiance`` is :func:`ibl_dr.evaluate.skies.clipped_sun_irradiance` of
    the map's sky and the capture's sun (not a number typed in): its luminance is the measured
    clear-hour DNI/DHI times the sky's."""

    scene = load_scene(PLAZA)
    sp = sun_position(scene.site, scene.capture.time)
    m = S.hdri_sky_map(PARK)
    Pd, how = S.clipped_sun_irradiance(sp.elevation_deg, m.Pa, S.sunsky_sun_colour(sp.direction))
    assert how["model"] == "tmy3_clear_hours"
    np.testing.assert_allclose(scene.capture.truth["sun_irradiance"], Pd, rtol=1e-5)
    Y = np.array([0.2126, 0.7152, 0.0722])
    ratio, hours = direct_to_diffuse(sp.elevation_deg)
    assert (Y @ Pd) / (Y @ m.Pa) == pytest.approx(ratio) and hours > 50
    assert 5 < ratio < 30  # a clear low sun: DNI/DHI of 13–24 in the TMY3 files' clear hours


# --------------------------------------------------------------------------- carried sky


@pytest.mark.mitsuba
def test_sky_source_is_the_measurement_at_its_sun_and_the_model_when_the_fit_is_exact():
    """At the capture's sun every method but ``model`` returns the measurement; for a capture of
    the model's own sky (exact fit) ``ratio`` and ``ratio-fixed`` return the model at any sun;
    ``ratio`` turns what the model cannot explain with the sun's azimuth."""

    l0 = direction_from_angles(25.0, 200.0)
    l1 = direction_from_angles(30.0, 230.0)
    M0 = sunsky_sky_map(l0, 32, 64, turbidity=3.0)
    src = SkyShapeSource(M0, l0, 3.0, np.ones(3), 0.0, 1.0)
    for method in ("ratio", "ratio-fixed", "capture"):
        assert np.array_equal(src.radiance(l0, method=method), M0)
    M1 = sunsky_sky_map(l1, 32, 64, turbidity=3.0)
    d = pixel_directions(32, 64)
    up = d[..., 1] > 0
    for method in ("ratio", "ratio-fixed", "model"):
        np.testing.assert_allclose(src.radiance(l1, method=method)[up], M1[up], rtol=1e-4)
    shape = src.shape(l1, height=16)
    np.testing.assert_allclose(horizontal_sky_irradiance(shape), 1.0, rtol=1e-12)
    cloud = M0.copy()
    cloud[8, 40] *= 3.0  # something the model does not have
    src = dataclasses.replace(src, L_measured=cloud)
    l_turned = direction_from_angles(25.0, 200.0 + 4 * 360.0 / 64)  # 4 columns further
    turned = src.radiance(l_turned, method="ratio")
    assert turned[8, 44, 0] / M0[8, 40, 0] == pytest.approx(3.0, rel=1e-3)
    fixed = src.radiance(l_turned, method="ratio-fixed")
    assert fixed[8, 40, 0] / sunsky_sky_map(l_turned, 32, 64, turbidity=3.0)[8, 40, 0] == (
        pytest.approx(3.0, rel=1e-3)
    )
    with pytest.raises(ValueError, match="carry method"):
        src.radiance(l1, method="spline")


@pytest.mark.mitsuba
def test_completion_corrects_the_fit_per_elevation_where_the_sky_was_hidden():
    """A sky that brightens toward the horizon more than Hosek–Wilkie does (the model × a
    factor of elevation, as real skies do: docs/SKIES.md), its low sky hidden over half the
    azimuths: the plain fit misses the hidden sky by the factor, the per-elevation completion
    gets it back to the model's own precision there, and ``complete_sky`` keeps the seen
    texels as they were."""

    H, W = 64, 128
    l = direction_from_angles(20.0, 200.0)
    d = pixel_directions(H, W)
    el = np.degrees(np.arcsin(np.clip(d[..., 1], -1, 1)))
    brighter = np.exp(0.6 * np.clip(1 - el / 30.0, 0, 1))[..., None]  # ×1.8 at the horizon
    truth = sunsky_sky_map(l, H, W, turbidity=3.0) * brighter * np.array([1.2, 1.0, 0.8])
    az = np.degrees(np.arctan2(d[..., 0], -d[..., 2])) % 360
    seen = (d[..., 1] > 0) & ~((az < 180) & (el < 35))
    fit = fit_sky(np.where(seen[..., None], truth, 0.0), seen, l)
    hidden = (d[..., 1] > 0.05) & ~seen
    plain = fit.model[hidden] / truth[hidden] - 1
    corrected = fit.completion[hidden] / truth[hidden] - 1
    assert np.abs(plain).mean() > 0.15 and np.abs(corrected).mean() < 0.03
    L = complete_sky(np.where(seen[..., None], truth, 0.0), seen, fit)
    assert np.array_equal(L[seen], truth[seen])
    Pa = horizontal_sky_irradiance(truth)
    np.testing.assert_allclose(horizontal_sky_irradiance(L), Pa, rtol=0.01)
    assert fit.completion_log_rms < 0.05 < fit.log_rms


@pytest.mark.mitsuba
@pytest.mark.gl
def test_overcast_relight_basis_swaps_the_sky_and_keeps_the_sun(offline_quick_parking):
    """The relight basis the renderer switches to when the estimate finds the CIE overcast sky
    (docs/SKIES.md §3): its sky texels the overcast sky (horizontal irradiance 1), its sun terms
    the captured basis's, its ``a`` on surfaces ρ/π·c with ``c`` in (0, 1.5] (a sky weight
    normalised to 1 on open ground), and made once for a basis."""

    maps = RL.load_envmaps(offline_quick_parking)
    rl = RL.SunRelighter(load_scene(PLAZA.parent / "parking"), maps, c_rays=8)
    base = rl.basis(maps.l_capture)
    oc = rl.overcast(base)
    assert rl.overcast(base) is oc and np.array_equal(oc.d, base.d)
    np.testing.assert_allclose(horizontal_sky_irradiance(oc.sky), 1.0, rtol=1e-9)
    d = pixel_directions(*oc.sky.shape[:2])
    zen, hor = oc.sky[0, 0, 1], oc.sky[d[..., 1] > 0][:, 1].min()
    assert zen / hor == pytest.approx(1 + 4 * np.exp(-0.7), rel=0.05)  # CIE 1: 3:1
    srf = maps.surface & np.all(maps.rho > 0.02, axis=-1)
    c = oc.a[srf] / (maps.rho[srf] / np.pi)
    assert np.all(c > 0) and np.all(c < 1.5)
