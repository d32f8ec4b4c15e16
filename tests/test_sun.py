"""Tests for ibl_dr.scene.sun: solar position (NREL SPA via pvlib), world-frame directions, and the
frames of Mitsuba's ``sunsky`` emitter (measured against Mitsuba, marked ``mitsuba``)."""

from __future__ import annotations

import datetime as dt

import numpy as np
import pandas as pd
import pytest

import ibl_dr  # noqa: F401  (sets DRJIT_LIBLLVM_PATH before drjit is imported)
from ibl_dr.core import backend
from ibl_dr.scene import sun
from ibl_dr.scene.sun import (
    SUNSKY_TIME_MODE_TO_WORLD,
    SUNSKY_TO_WORLD,
    TIME_MODE_LOCAL_TO_WORLD,
    Site,
    SunBelowHorizon,
    angles_from_direction,
    direction_from_angles,
    mitsuba_time_mode_sun_to_world,
    parse_time,
    sun_direction,
    sun_position,
    sun_positions,
    sunsky_local_from_world,
    sunsky_time_params,
)

AALBORG = Site(57.05, 9.92, 0.0, "Europe/Copenhagen")
SYDNEY = Site(-33.87, 151.21, 0.0, "Australia/Sydney")
USHUAIA = Site(-54.8, -68.3, 0.0, "America/Argentina/Ushuaia")


def angle_deg(a, b) -> np.ndarray:
    a = np.asarray(a, float)
    b = np.asarray(b, float)
    c = np.sum(a * b, -1) / (np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1))
    return np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))


# ------------------------------------------------------------------------------------------
# Fast unit tests (no Mitsuba)
# ------------------------------------------------------------------------------------------


def test_direction_convention_cardinal_points():
    np.testing.assert_allclose(direction_from_angles(0, 0), [0, 0, -1], atol=1e-15)  # north
    np.testing.assert_allclose(direction_from_angles(0, 90), [1, 0, 0], atol=1e-15)  # east
    np.testing.assert_allclose(direction_from_angles(0, 180), [0, 0, 1], atol=1e-15)  # south
    np.testing.assert_allclose(direction_from_angles(0, 270), [-1, 0, 0], atol=1e-15)  # west
    np.testing.assert_allclose(direction_from_angles(90, 123), [0, 1, 0], atol=1e-15)  # zenith


def test_direction_angles_round_trip():
    rng = np.random.default_rng(0)
    el = rng.uniform(-89.9, 89.9, 500)
    az = rng.uniform(0, 360, 500)
    d = direction_from_angles(el, az)
    assert d.shape == (500, 3) and d.dtype == np.float64
    np.testing.assert_allclose(np.linalg.norm(d, axis=-1), 1.0, atol=1e-14)
    el2, az2 = angles_from_direction(d)
    np.testing.assert_allclose(el2, el, atol=1e-9)
    np.testing.assert_allclose((az2 - az + 180) % 360 - 180, 0.0, atol=1e-9)
    # scalar in, scalars out; non-unit input is normalised
    e, a = angles_from_direction(3.0 * direction_from_angles(12.5, 301.0))
    assert isinstance(e, float) and isinstance(a, float)
    assert e == pytest.approx(12.5) and a == pytest.approx(301.0)
    assert angles_from_direction([0.0, 2.0, 0.0]) == (90.0, 0.0)
    # broadcasting
    assert direction_from_angles(np.zeros((4, 1)), np.zeros(5)).shape == (4, 5, 3)


@pytest.mark.parametrize("bad", [[0.0, 0.0, 0.0], [1.0, 2.0], [np.nan, 0, 1], 5.0])
def test_angles_from_direction_rejects_bad_input(bad):
    with pytest.raises(ValueError):
        angles_from_direction(bad)


def test_direction_from_angles_rejects_nonfinite():
    with pytest.raises(ValueError):
        direction_from_angles(np.nan, 10.0)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"latitude_deg": 91.0, "longitude_deg": 0.0}, "latitude_deg"),
        ({"latitude_deg": -90.5, "longitude_deg": 0.0}, "latitude_deg"),
        ({"latitude_deg": 0.0, "longitude_deg": 180.01}, "longitude_deg"),
        ({"latitude_deg": 0.0, "longitude_deg": -200}, "longitude_deg"),
        ({"latitude_deg": float("nan"), "longitude_deg": 0.0}, "latitude_deg"),
        ({"latitude_deg": "57", "longitude_deg": 0.0}, "latitude_deg"),
        ({"latitude_deg": True, "longitude_deg": 0.0}, "latitude_deg"),
        ({"latitude_deg": 0.0, "longitude_deg": 0.0, "altitude_m": float("inf")}, "altitude_m"),
        ({"latitude_deg": 0.0, "longitude_deg": 0.0, "timezone": "Mars/Olympus"}, "timezone"),
        ({"latitude_deg": 0.0, "longitude_deg": 0.0, "timezone": "../etc/passwd"}, "timezone"),
        ({"latitude_deg": 0.0, "longitude_deg": 0.0, "timezone": ""}, "timezone"),
        ({"latitude_deg": 0.0, "longitude_deg": 0.0, "timezone": 2}, "timezone"),
    ],
)
def test_site_validation_names_field_and_value(kwargs, field):
    with pytest.raises(ValueError, match=field) as exc:
        Site(**kwargs)
    assert repr(kwargs[field]) in str(exc.value)


def test_site_accepts_bounds_and_is_frozen():
    s = Site(-90, 180, timezone="Pacific/Auckland")
    assert s.latitude_deg == -90.0 and isinstance(s.latitude_deg, float)
    assert Site(90.0, -180.0).timezone == "UTC"
    with pytest.raises(AttributeError):
        s.latitude_deg = 0.0  # type: ignore[misc]


def test_parse_time_naive_is_site_local_time_and_offsets_are_kept():
    # Copenhagen is UTC+2 in June (DST), UTC+1 in January
    assert parse_time("2024-06-21T14:00", AALBORG) == pd.Timestamp("2024-06-21T12:00Z")
    assert parse_time("2024-01-10T14:00", AALBORG) == pd.Timestamp("2024-01-10T13:00Z")
    # an explicit offset wins over the site's zone
    t = parse_time("2024-06-21T14:00+05:30", AALBORG)
    assert t == pd.Timestamp("2024-06-21T08:30Z")
    assert str(t.tz) == "UTC"
    assert parse_time("2024-06-21T14:00Z", AALBORG) == pd.Timestamp("2024-06-21T14:00Z")
    # datetime objects, naive and aware
    assert parse_time(dt.datetime(2024, 6, 21, 14), AALBORG) == pd.Timestamp("2024-06-21T12:00Z")
    aware = dt.datetime(2024, 6, 21, 14, tzinfo=dt.timezone(dt.timedelta(hours=-3)))
    assert parse_time(aware, AALBORG) == pd.Timestamp("2024-06-21T17:00Z")
    assert parse_time(np.datetime64("2024-06-21T14:00"), SYDNEY) == pd.Timestamp(
        "2024-06-21T04:00Z"
    )
    # a UTC site reads naive times as UTC
    assert parse_time("2024-06-21T14:00", Site(0, 0)) == pd.Timestamp("2024-06-21T14:00Z")


@pytest.mark.parametrize("bad", ["garbage", "now", "", "NaT", "2024-13-40T00:00"])
def test_parse_time_rejects_bad_strings(bad):
    with pytest.raises(ValueError):
        parse_time(bad, AALBORG)


def test_parse_time_rejects_dst_gaps_and_overlaps_and_bad_types():
    with pytest.raises(ValueError, match="daylight"):
        parse_time("2024-03-31T02:30", AALBORG)  # skipped by the spring-forward
    with pytest.raises(ValueError, match="daylight"):
        parse_time("2024-10-27T02:30", AALBORG)  # happens twice
    assert parse_time("2024-10-27T02:30+01:00", AALBORG) == pd.Timestamp("2024-10-27T01:30Z")
    with pytest.raises(TypeError):
        parse_time(1718971200, AALBORG)


def test_night_raises_sun_below_horizon():
    t = "2024-12-21T00:00"  # local midnight in Aalborg
    pos = sun_position(AALBORG, t)
    assert not pos.above_horizon and not pos.apparent_above_horizon
    assert pos.elevation_deg < -40
    assert pos.direction[1] < 0 and np.linalg.norm(pos.direction) == pytest.approx(1.0)
    with pytest.raises(SunBelowHorizon) as exc:
        sun_direction(AALBORG, t)
    assert isinstance(exc.value, ValueError)
    assert exc.value.elevation_deg == pytest.approx(pos.elevation_deg)
    assert f"{pos.elevation_deg:.3f}" in str(exc.value)


def test_day_direction_matches_position_and_is_from_true_elevation():
    t = "2024-06-21T10:00"
    pos = sun_position(AALBORG, t)
    d = sun_direction(AALBORG, t)
    np.testing.assert_allclose(d, pos.direction)
    np.testing.assert_allclose(d, direction_from_angles(pos.elevation_deg, pos.azimuth_deg))
    assert pos.above_horizon and pos.elevation_deg > 0
    assert pos.time_utc == pd.Timestamp("2024-06-21T08:00Z")
    assert 0 <= pos.azimuth_deg < 360
    assert pos.zenith_deg == pytest.approx(90 - pos.elevation_deg)
    assert not pos.direction.flags.writeable
    d[0] = 99.0  # sun_direction returns a copy the caller may modify
    assert pos.direction[0] != 99.0


def test_refraction_band_true_elevation_decides_above_horizon():
    # Aalborg sunrise, 21 June: find a minute where the true sun is just below the horizon but
    # refraction lifts its apparent centre above it.
    times = pd.date_range("2024-06-21T02:00Z", "2024-06-21T03:30Z", freq="1min")
    p = sun_positions(AALBORG, times)
    band = np.flatnonzero((p.elevation_deg < -0.1) & (p.apparent_elevation_deg > 0))
    assert band.size > 0
    pos = p[int(band[0])]
    assert not pos.above_horizon and pos.apparent_above_horizon
    assert pos.direction[1] < 0
    with pytest.raises(SunBelowHorizon):
        sun_direction(AALBORG, pos.time_utc)
    # refraction is positive and about 0.5° at the horizon, 0.1° near 9° elevation
    assert 0.3 < pos.apparent_elevation_deg - pos.elevation_deg < 0.8
    nine = int(np.argmin(np.abs(p.elevation_deg - 9.0)))
    assert 0.05 < p.apparent_elevation_deg[nine] - p.elevation_deg[nine] < 0.15
    np.testing.assert_array_equal(p.above_horizon, p.direction[:, 1] > 0)


@pytest.mark.parametrize("lat", [57.05, 0.0, -33.87])
def test_equinox_noon_elevation_is_90_minus_latitude(lat):
    # pvlib-independent reasoning: on an equinox the declination is ≈ 0, so the highest sun of
    # the day stands at 90° − |φ|, due south in the north and due north in the south.
    site = Site(lat, 0.0)
    times = pd.date_range("2024-03-20T11:30Z", "2024-03-20T12:30Z", freq="30s")
    p = sun_positions(site, times)
    i = int(np.argmax(p.elevation_deg))
    assert p.elevation_deg[i] == pytest.approx(90 - abs(lat), abs=0.5)
    noon = p.time_utc[i]
    assert abs((noon - pd.Timestamp("2024-03-20T12:07Z")).total_seconds()) < 120  # EoT ≈ −7 min
    if lat > 0:
        assert p.azimuth_deg[i] == pytest.approx(180.0, abs=1.0)
    elif lat < 0:
        assert min(p.azimuth_deg[i], 360 - p.azimuth_deg[i]) < 1.0


def test_sun_positions_vectorised_matches_scalar_and_accepts_mixed_inputs():
    times = ["2024-06-21T12:00", dt.datetime(2024, 6, 21, 15, 0), "2024-06-21T20:00Z"]
    p = sun_positions(AALBORG, times)
    assert len(p) == 3 and p.direction.shape == (3, 3) and p.above_horizon.dtype == bool
    for i, t in enumerate(times):
        s = sun_position(AALBORG, t)
        np.testing.assert_allclose(p.direction[i], s.direction, atol=1e-12)
        assert p.time_utc[i] == s.time_utc
    naive_idx = pd.DatetimeIndex(["2024-06-21T12:00", "2024-06-21T15:00"])
    q = sun_positions(AALBORG, naive_idx)
    np.testing.assert_allclose(q.direction, p.direction[:2])
    assert len(sun_positions(AALBORG, [])) == 0
    with pytest.raises(TypeError):
        sun_positions((57.05, 9.92), times)


def test_sunsky_local_frame_helpers():
    d = direction_from_angles(20.0, 130.0)
    loc = sunsky_local_from_world(d)
    # local Z is up, X east, Y north, and SUNSKY_TO_WORLD takes it back
    assert loc[2] == pytest.approx(np.sin(np.radians(20.0)))
    np.testing.assert_allclose(SUNSKY_TO_WORLD[:3, :3] @ loc, d, atol=1e-15)
    np.testing.assert_allclose(sunsky_local_from_world(np.stack([d, d]))[1], loc)
    np.testing.assert_allclose(sunsky_local_from_world([0, 0, -1]), [0, 1, 0], atol=1e-15)
    # time-mode local frame: X south, Y west, Z up (measured), a reflection of geography
    np.testing.assert_allclose(mitsuba_time_mode_sun_to_world([1, 0, 0]), [0, 0, 1])  # south
    np.testing.assert_allclose(mitsuba_time_mode_sun_to_world([0, 1, 0]), [-1, 0, 0])  # west
    np.testing.assert_allclose(mitsuba_time_mode_sun_to_world([0, 0, 1]), [0, 1, 0])  # up
    assert np.linalg.det(TIME_MODE_LOCAL_TO_WORLD) == pytest.approx(-1.0)
    el, az = 33.0, 250.0
    e, a = np.radians(el), np.radians(az)
    d_local = [-np.cos(e) * np.cos(a), -np.cos(e) * np.sin(a), np.sin(e)]  # atan2(y,x) = az−180
    np.testing.assert_allclose(
        mitsuba_time_mode_sun_to_world(d_local), direction_from_angles(el, az)
    )
    traversed = SUNSKY_TO_WORLD[:3, :3] @ np.asarray(d_local)
    np.testing.assert_allclose(
        mitsuba_time_mode_sun_to_world(traversed, emitter_to_world=SUNSKY_TO_WORLD),
        direction_from_angles(el, az),
        atol=1e-12,
    )
    np.testing.assert_allclose(SUNSKY_TIME_MODE_TO_WORLD[:3, :3], TIME_MODE_LOCAL_TO_WORLD)


def test_sunsky_time_params_uses_local_clock_and_utc_offset():
    p = sunsky_time_params(AALBORG, "2024-06-21T11:15:30.5Z")
    assert p["timezone"] == 2.0 and p["hour"] == 13.0 and p["minute"] == 15.0
    assert p["second"] == pytest.approx(30.5)
    assert (p["year"], p["month"], p["day"]) == (2024, 6, 21)
    # Sydney local date runs ahead of UTC (AEDT, +11 in December)
    p = sunsky_time_params(SYDNEY, "2024-12-21T20:00Z")
    assert (p["day"], p["hour"], p["timezone"]) == (22, 7.0, 11.0)
    assert p["latitude"] == -33.87 and p["longitude"] == 151.21


# ------------------------------------------------------------------------------------------
# Against Mitsuba's sunsky emitter
# ------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def mi():

    try:
        m = backend.mitsuba()
    except (backend.BackendError, ImportError) as exc:  # pragma: no cover
        pytest.skip(f"Mitsuba unavailable: {exc}")
    level = m.log_level()
    m.set_log_level(m.LogLevel.Error)  # time mode warns for every sun below the horizon
    yield m
    m.set_log_level(level)


def _radiance(mi, emitter: dict, d: np.ndarray) -> np.ndarray:
    """Mean RGB radiance of the scene's environment emitter seen along world directions d."""
    import drjit as dr

    scene = mi.load_dict({"type": "scene", "sky": emitter})
    si = dr.zeros(mi.SurfaceInteraction3f, d.shape[0])
    si.wi = mi.Vector3f(np.ascontiguousarray(-d.T, dtype=np.float32))
    L = scene.environment().eval(si)
    return np.mean([np.array(L[c]) for c in range(3)], axis=0)


def _latlong_grid(step_deg: float):
    el = np.arange(-3 + step_deg / 2, 90, step_deg)
    az = np.arange(step_deg / 2, 360, step_deg)
    E, A = np.meshgrid(el, az, indexing="ij")
    return direction_from_angles(E, A).reshape(-1, 3), np.cos(np.radians(E)).ravel()


def _find_sun(mi, emitter: dict):
    """Brightest world direction of a sunsky emitter and the centre of its sun disc.

    A 0.3° (elevation × azimuth) grid over the sky cannot miss the disc (radius 0.268°, grid
    half-diagonal ≤ 0.21°); a 0.02° patch around the brightest sample then gives the disc's
    centre. Returns (brightest grid direction, disc centre, disc / median-sky radiance)."""
    d, _ = _latlong_grid(0.3)
    lum = _radiance(mi, emitter, d)
    i = int(np.argmax(lum))
    assert lum[i] > 0, "emitter is black everywhere"
    c = d[i]
    u = np.cross(c, [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(u, c)
    s = np.tan(np.radians(np.linspace(-0.8, 0.8, 81)))
    X, Y = np.meshgrid(s, s)
    p = c + X.reshape(-1, 1) * u + Y.reshape(-1, 1) * v
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    lp = _radiance(mi, emitter, p)
    disc = lp > 0.5 * lp.max()
    centre = p[disc].mean(0)
    centre /= np.linalg.norm(centre)
    sky = np.median(lum[lum > 0])
    return c, centre, float(lp.max() / sky)


@pytest.mark.mitsuba
def test_sunsky_to_world_is_mitsubas_rotation(mi):
    T = np.array(mi.ScalarTransform4f().rotate([1, 0, 0], -90).matrix, dtype=np.float64)
    np.testing.assert_allclose(T, SUNSKY_TO_WORLD, atol=1e-6)


@pytest.mark.mitsuba
def test_sunsky_zenith_is_world_up(mi):
    em = {
        "type": "sunsky",
        "sun_direction": direction_from_angles(40.0, 200.0).tolist(),
        "to_world": mi.ScalarTransform4f(SUNSKY_TO_WORLD),
    }
    d = direction_from_angles([90.0, 30.0, 1.0, -1.0, -30.0, -90.0], [0, 45, 300, 300, 10, 0])
    L = _radiance(mi, em, d)
    assert np.all(L[:3] > 0) and np.all(L[3:] == 0)


@pytest.mark.mitsuba
@pytest.mark.parametrize(
    "d",
    [
        direction_from_angles(20.0, 130.0),
        direction_from_angles(63.0, 251.0),
        direction_from_angles(3.0, 75.0),
        sun_direction(AALBORG, "2024-09-01T17:00"),
    ],
    ids=["el20", "el63", "low-el3", "aalborg"],
)
def test_sunsky_renders_sun_at_world_direction(mi, d):
    """Mitsuba 3.9.1 takes sun_direction in WORLD coordinates; to_world orients the sky."""
    em = {
        "type": "sunsky",
        "sun_direction": d.tolist(),
        "to_world": mi.ScalarTransform4f(SUNSKY_TO_WORLD),
    }
    brightest, centre, ratio = _find_sun(mi, em)
    assert angle_deg(brightest, d) <= 0.5  # disc radius + grid half-diagonal
    assert angle_deg(centre, d) <= 0.1  # the real disc (0.27° radius), 0.02° patch
    assert ratio > 1e3  # it is the sun, not a bright patch of sky


@pytest.mark.mitsuba
def test_sunsky_sun_direction_is_not_local(mi):
    """Pins the measured semantics: the local-frame vector does not put the sun at d."""
    d = direction_from_angles(20.0, 130.0)
    em = {
        "type": "sunsky",
        "sun_direction": sunsky_local_from_world(d).tolist(),
        "to_world": mi.ScalarTransform4f(SUNSKY_TO_WORLD),
    }
    grid, _ = _latlong_grid(2.0)
    L = _radiance(mi, em, grid)
    # (0.720, −0.604, 0.342) is read as a world direction: local elevation asin(−0.604) < 0,
    # so sun and sky are black
    assert np.all(L == 0)


# (site, time): ≥ 5 per site, low suns (0 < el < 5°) and suns below the horizon included.
# Naive times are local clock time at the site; "Z" times are UTC.
TIME_MODE_CASES = [
    (AALBORG, "2024-06-21T13:15"),
    (AALBORG, "2024-03-20T12:00"),
    (AALBORG, "2024-12-21T09:45"),  # low, 3.3°
    (AALBORG, "2024-06-21T04:50"),  # low, 1.5°, summer time
    (AALBORG, "2024-10-27T16:20"),  # low, 2.4°, the day DST ends
    (AALBORG, "2025-01-15T00:30"),  # night (local date ≠ UTC date)
    (SYDNEY, "2024-06-21T13:00"),
    (SYDNEY, "2025-01-15T10:00"),  # AEDT
    (SYDNEY, "2024-06-21T07:20"),  # low, 2.8°
    (SYDNEY, "2024-06-21T16:45"),  # low, 0.8°
    (SYDNEY, "2024-09-02T00:10"),  # night
    (SYDNEY, "2024-12-21T21:00Z"),  # UTC given
    (USHUAIA, "2024-06-21T10:10"),  # low, 0.3°
    (USHUAIA, "2024-06-21T12:00"),
]


def _time_mode_local(mi, site, t, utc=False):
    if utc:  # the same instant as UTC clock time with timezone 0
        u = parse_time(t, site)
        params = dict(sunsky_time_params(Site(site.latitude_deg, site.longitude_deg), u))
    else:
        params = sunsky_time_params(site, t)
    emitter = mi.load_dict({"type": "sunsky", **params})
    return np.array(mi.traverse(emitter)["sun_direction"], dtype=np.float64).ravel()


def test_time_mode_cases_cover_low_and_night_suns():
    for site in (AALBORG, SYDNEY):
        el = np.array([sun_position(s, t).elevation_deg for s, t in TIME_MODE_CASES if s is site])
        assert el.size >= 5
        assert np.any((el > 0) & (el < 5)) and np.any(el < 0) and np.any(el > 20)


@pytest.mark.mitsuba
@pytest.mark.parametrize(
    ("site", "t"), TIME_MODE_CASES, ids=[f"{s.timezone}-{t}" for s, t in TIME_MODE_CASES]
)
def test_mitsuba_time_mode_matches_spa(mi, site, t):
    ours = sun_position(site, t)
    d_local = _time_mode_local(mi, site, t)
    d_mi = mitsuba_time_mode_sun_to_world(d_local)
    assert angle_deg(d_mi, ours.direction) <= 0.1
    el_mi, _ = angles_from_direction(d_mi)
    assert el_mi == pytest.approx(ours.elevation_deg, abs=0.05)  # true, unrefracted elevation
    assert (d_local[2] > 0) == ours.above_horizon  # both agree on below-horizon suns
    # local clock + UTC offset and UTC clock with timezone 0 are the same instant to Mitsuba
    np.testing.assert_allclose(_time_mode_local(mi, site, t, utc=True), d_local, atol=2e-5)


@pytest.mark.mitsuba
def test_mitsuba_agrees_sun_in_refraction_band_is_down(mi):
    """True elevation ≈ −0.3°, apparent > 0: Mitsuba's sky is black, like above_horizon."""
    times = pd.date_range("2024-06-21T02:00Z", "2024-06-21T03:00Z", freq="1min")
    p = sun_positions(AALBORG, times)
    i = int(np.argmin(np.abs(p.elevation_deg + 0.3)))
    pos = p[i]
    assert pos.apparent_elevation_deg > 0 and not pos.above_horizon
    d_local = _time_mode_local(mi, AALBORG, pos.time_utc)
    assert d_local[2] < 0
    params = sunsky_time_params(AALBORG, pos.time_utc)
    grid, _ = _latlong_grid(2.0)
    em = {"type": "sunsky", **params, "to_world": mi.ScalarTransform4f(SUNSKY_TIME_MODE_TO_WORLD)}
    assert np.all(_radiance(mi, em, grid) == 0)


@pytest.mark.mitsuba
def test_time_mode_needs_the_reflection_to_render_the_geographic_sun(mi):
    t = "2024-09-01T08:30"  # morning sun in the south-east-east of Aalborg
    d = sun_direction(AALBORG, t)
    params = sunsky_time_params(AALBORG, t)
    em = {"type": "sunsky", **params, "to_world": mi.ScalarTransform4f(SUNSKY_TIME_MODE_TO_WORLD)}
    _, centre, _ = _find_sun(mi, em)
    assert angle_deg(centre, d) <= 0.1
    # traversed sun_direction is world (to_world · local) once to_world is set
    traversed = np.array(mi.traverse(mi.load_dict(em))["sun_direction"], dtype=np.float64).ravel()
    np.testing.assert_allclose(
        mitsuba_time_mode_sun_to_world(traversed, emitter_to_world=SUNSKY_TIME_MODE_TO_WORLD),
        mitsuba_time_mode_sun_to_world(_time_mode_local(mi, AALBORG, t)),
        atol=1e-5,
    )
    # a rotation (SUNSKY_TO_WORLD) mirrors it in the vertical plane through south-east
    em_rot = dict(em, to_world=mi.ScalarTransform4f(SUNSKY_TO_WORLD))
    _, centre_rot, _ = _find_sun(mi, em_rot)
    assert angle_deg(centre_rot, d) > 5.0
    np.testing.assert_allclose(centre_rot, [d[2], d[1], d[0]], atol=2e-3)


def test_module_has_no_mitsuba_import():
    import inspect

    src = inspect.getsource(sun)
    assert "import mitsuba" not in src and "import drjit" not in src
