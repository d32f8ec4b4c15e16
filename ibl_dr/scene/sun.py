"""Solar position for a site and time, in the project's world frame, and Mitsuba ``sunsky`` frames.

World frame (docs/CONVENTIONS.md): right-handed, metres, **+Y up, +X east, −Z north**. The sun
vector points from the scene *to* the sun. Azimuth follows pvlib: degrees clockwise from north
(east 90°). A direction with elevation ``el`` and azimuth ``az`` is ::

    d = (cos el · sin az,  sin el,  −cos el · cos az)

Solar position: pvlib's NREL SPA (Reda & Andreas, *Solar Energy* 76(5), 2004), pvlib's defaults
for ΔT, pressure and temperature. ``elevation_deg`` is SPA's true (unrefracted) elevation: the
direction is built from it and it decides ``above_horizon`` (so ``above_horizon ⇔ direction[1] >
0``, as Mitsuba's ``sunsky`` goes black below it); ``apparent_elevation_deg`` adds refraction
(≈ +0.5° at the horizon), what a camera sees (``apparent_above_horizon``).

Mitsuba ``sunsky`` (3.9.1, measured; ``tests/test_sun.py``): ``sun_direction`` is taken in world
coordinates, and :data:`SUNSKY_TO_WORLD` only orients the sky (local Z → world +Y). Its time
mode's local frame is X south, Y west, Z up (left-handed): :func:`mitsuba_time_mode_sun_to_world`
and :data:`SUNSKY_TIME_MODE_TO_WORLD` map it; its elevation is within 0.05° of SPA's true one.
Render with ``sun_direction=d`` from here and ``to_world=SUNSKY_TO_WORLD``. The measurements,
and why the true elevation decides: docs/CONVENTIONS.md, "Sun: which elevation, and Mitsuba
``sunsky``'s frames".
"""

from __future__ import annotations

import datetime as _dt
import math
import zoneinfo
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
import pandas as pd

__all__ = [
    "SUNSKY_TIME_MODE_TO_WORLD",
    "SUNSKY_TO_WORLD",
    "TIME_MODE_LOCAL_TO_WORLD",
    "Site",
    "SunBelowHorizon",
    "SunPosition",
    "SunPositions",
    "angles_from_direction",
    "direction_from_angles",
    "first_beyond",
    "frame_suns",
    "mitsuba_time_mode_sun_to_world",
    "parse_time",
    "sun_beyond",
    "sun_direction",
    "sun_position",
    "sun_positions",
    "sunsky_local_from_world",
    "sunsky_time_params",
]

#: ``sunsky`` local → world for ``sun_direction`` mode: rotation about +X by −90°, equal to
#: ``mi.ScalarTransform4f().rotate([1, 0, 0], -90)`` (4×4 float64; local Z → +Y up,
#: local X → +X east, local Y → −Z north). Pass as ``mi.ScalarTransform4f(SUNSKY_TO_WORLD)``.
SUNSKY_TO_WORLD = np.array(
    [
        [1.0, 0.0, 0.0, 0.0],
        [0.0, 0.0, 1.0, 0.0],
        [0.0, -1.0, 0.0, 0.0],
        [0.0, 0.0, 0.0, 1.0],
    ]
)
SUNSKY_TO_WORLD.setflags(write=False)

#: Mitsuba ``sunsky`` *time-mode* local frame (X south, Y west, Z up; measured) → world frame:
#: ``(x, y, z) ↦ (−y, z, x)``. 3×3 float64, orthogonal, determinant −1 (a reflection).
TIME_MODE_LOCAL_TO_WORLD = np.array(
    [
        [0.0, -1.0, 0.0],
        [0.0, 0.0, 1.0],
        [1.0, 0.0, 0.0],
    ]
)
TIME_MODE_LOCAL_TO_WORLD.setflags(write=False)

#: ``to_world`` (4×4 float64) that makes a *time-mode* ``sunsky`` emitter render the sun at its
#: geographic direction in our world frame (a reflection; see the module docstring).
SUNSKY_TIME_MODE_TO_WORLD = np.eye(4)
SUNSKY_TIME_MODE_TO_WORLD[:3, :3] = TIME_MODE_LOCAL_TO_WORLD
SUNSKY_TIME_MODE_TO_WORLD.setflags(write=False)

_SUNSKY_R = SUNSKY_TO_WORLD[:3, :3]


# --------------------------------------------------------------------------------------------
# Site and time
# --------------------------------------------------------------------------------------------


def _real(name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name}={value!r} must be a real number")
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"{name}={value!r} must be finite")
    return v


def _zone(name: str) -> zoneinfo.ZoneInfo:
    if not isinstance(name, str) or not name:
        raise ValueError(
            f"timezone={name!r} must be an IANA time-zone name such as 'Europe/Copenhagen'"
        )
    try:
        return zoneinfo.ZoneInfo(name)
    except (zoneinfo.ZoneInfoNotFoundError, ValueError, OSError) as exc:
        raise ValueError(
            f"timezone={name!r} is not a valid IANA time-zone name "
            "(e.g. 'Europe/Copenhagen', 'UTC')"
        ) from exc


@dataclass(frozen=True)
class Site:
    """An observer on the Earth.

    ``latitude_deg`` ∈ [−90, 90] (north positive), ``longitude_deg`` ∈ [−180, 180] (east
    positive), ``altitude_m`` above mean sea level (metres; sets SPA's default pressure), and
    ``timezone`` an IANA name (``zoneinfo``) used to read naive times (see :func:`parse_time`).
    Bad values raise ``ValueError`` naming the field and the value."""

    latitude_deg: float
    longitude_deg: float
    altitude_m: float = 0.0
    timezone: str = "UTC"

    def __post_init__(self):
        lat = _real("latitude_deg", self.latitude_deg)
        if not -90.0 <= lat <= 90.0:
            raise ValueError(f"latitude_deg={self.latitude_deg!r} is outside [-90, 90]")
        lon = _real("longitude_deg", self.longitude_deg)
        if not -180.0 <= lon <= 180.0:
            raise ValueError(f"longitude_deg={self.longitude_deg!r} is outside [-180, 180]")
        alt = _real("altitude_m", self.altitude_m)
        _zone(self.timezone)
        object.__setattr__(self, "latitude_deg", lat)
        object.__setattr__(self, "longitude_deg", lon)
        object.__setattr__(self, "altitude_m", alt)

    @property
    def zone(self) -> zoneinfo.ZoneInfo:
        """The site's time zone as a ``zoneinfo.ZoneInfo``."""
        return zoneinfo.ZoneInfo(self.timezone)


TimeLike = str | _dt.datetime | pd.Timestamp | np.datetime64


def _localize(ts: pd.Timestamp, site: Site, original) -> pd.Timestamp:
    try:
        return ts.tz_localize(site.zone, ambiguous="raise", nonexistent="raise")
    except Exception as exc:  # pandas raises ValueError subclasses for DST gaps/overlaps
        raise ValueError(
            f"time {original!r} has no UTC offset and is ambiguous or does not exist in "
            f"{site.timezone} (daylight-saving change); give an explicit offset such as "
            "'+02:00' or 'Z'"
        ) from exc


def parse_time(value: TimeLike, site: Site) -> pd.Timestamp:
    """A time as a tz-aware UTC ``pandas.Timestamp``.

    ``value`` is an ISO-8601 string (``'2024-06-21T14:30'``, ``'2024-06-21T12:30Z'``,
    ``'2024-06-21T14:30+02:00'``), a ``datetime``/``pandas.Timestamp`` or a
    ``numpy.datetime64``. A time **with** an offset or tzinfo is taken as that instant. A
    **naive** time (no offset) is local clock time **in the site's time zone**
    (``site.timezone``), daylight saving included; a naive time that is ambiguous or skipped by a
    DST change raises ``ValueError``. Unparsable strings raise ``ValueError``; other types
    ``TypeError``."""
    if isinstance(value, str):
        if value.strip().lower() in {"now", "today", "tomorrow", "yesterday", "nat", ""}:
            raise ValueError(f"time {value!r} is not an ISO-8601 date-time")
        try:
            ts = pd.Timestamp(value)
        except ValueError as exc:
            raise ValueError(f"time {value!r} is not an ISO-8601 date-time") from exc
    elif isinstance(value, (_dt.datetime, np.datetime64)):
        ts = pd.Timestamp(value)
    else:
        raise TypeError(
            f"time must be an ISO-8601 string, datetime or numpy.datetime64, got "
            f"{type(value).__name__}"
        )
    if ts is pd.NaT or pd.isna(ts):
        raise ValueError(f"time {value!r} is not a valid time (NaT)")
    if ts.tzinfo is None:
        ts = _localize(ts, site, value)
    return ts.tz_convert("UTC")


def _parse_times(times, site: Site) -> pd.DatetimeIndex:
    if isinstance(times, (str, _dt.datetime, np.datetime64)):
        times = [times]
    if isinstance(times, pd.DatetimeIndex):
        idx = times
        if idx.tz is None:
            try:
                idx = idx.tz_localize(site.zone, ambiguous="raise", nonexistent="raise")
            except Exception as exc:
                raise ValueError(
                    f"naive times are ambiguous or do not exist in {site.timezone} "
                    "(daylight-saving change); give explicit offsets"
                ) from exc
        return idx.tz_convert("UTC")
    if not isinstance(times, Iterable):
        raise TypeError(f"times must be an iterable of times, got {type(times).__name__}")
    stamps = [parse_time(t, site) for t in times]
    return pd.DatetimeIndex(stamps, tz="UTC") if stamps else pd.DatetimeIndex([], tz="UTC")


# --------------------------------------------------------------------------------------------
# Directions
# --------------------------------------------------------------------------------------------


def direction_from_angles(elevation_deg, azimuth_deg) -> np.ndarray:
    """Unit world direction(s) from elevation and azimuth.

    ``elevation_deg`` (degrees above the horizon) and ``azimuth_deg`` (degrees clockwise from
    north, pvlib's convention) broadcast together; the result has their broadcast shape + (3,),
    float64: ``(cos el · sin az, sin el, −cos el · cos az)`` in the +Y-up, +X-east, −Z-north
    frame."""
    el = np.radians(np.asarray(elevation_deg, dtype=np.float64))
    az = np.radians(np.asarray(azimuth_deg, dtype=np.float64))
    if not (np.all(np.isfinite(el)) and np.all(np.isfinite(az))):
        raise ValueError("elevation_deg and azimuth_deg must be finite")
    el, az = np.broadcast_arrays(el, az)
    c = np.cos(el)
    return np.stack([c * np.sin(az), np.sin(el), -c * np.cos(az)], axis=-1)


def _as_directions(d, name: str = "d") -> np.ndarray:
    a = np.asarray(d, dtype=np.float64)
    if a.ndim == 0 or a.shape[-1] != 3:
        raise ValueError(f"{name} must have shape (..., 3), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite")
    return a


def angles_from_direction(d) -> tuple[np.ndarray | float, np.ndarray | float]:
    """``(elevation_deg, azimuth_deg)`` of world direction(s) ``d`` of shape (..., 3).

    ``d`` need not be unit length (zero vectors raise ``ValueError``). Azimuth is in [0, 360),
    clockwise from north; for a vertical direction it is undefined and returned as 0. Inverse of
    :func:`direction_from_angles`. Scalars for a single (3,) input."""
    a = _as_directions(d)
    n = np.linalg.norm(a, axis=-1)
    if np.any(n == 0.0):
        raise ValueError("d contains a zero vector; its angles are undefined")
    u = a / n[..., None]
    el = np.degrees(np.arcsin(np.clip(u[..., 1], -1.0, 1.0)))
    az = np.degrees(np.arctan2(u[..., 0], -u[..., 2])) % 360.0
    az = np.where(np.hypot(u[..., 0], u[..., 2]) < 1e-12, 0.0, az)
    if a.ndim == 1:
        return float(el), float(az)
    return el, az


def sunsky_local_from_world(d_world) -> np.ndarray:
    """World direction(s) (..., 3) expressed in the ``sunsky`` emitter's local frame (Z up,
    X east, Y north) under ``to_world = SUNSKY_TO_WORLD``: ``(x, −z, y)``, float64.

    Note: Mitsuba 3.9.1 expects the ``sun_direction`` *parameter* in world coordinates (it applies
    ``to_world⁻¹`` itself) — pass the world direction there, not this. This function gives the
    direction the emitter works with internally (e.g. its local elevation ``asin(z)``)."""
    a = _as_directions(d_world, "d_world")
    return a @ _SUNSKY_R  # row vectors: (R^T d)^T = d^T R


def mitsuba_time_mode_sun_to_world(d_local, emitter_to_world=None) -> np.ndarray:
    """Sun direction of a *time-mode* ``sunsky`` emitter → our world frame (..., 3) float64.

    ``d_local`` is the emitter's local sun direction — ``mi.traverse(emitter)['sun_direction']``
    when ``to_world`` is the identity (the default). Its axes were measured to be X = south,
    Y = west, Z = up, so the map is ``(x, y, z) ↦ (−y, z, x)`` (:data:`TIME_MODE_LOCAL_TO_WORLD`).
    If the emitter had a ``to_world``, the traversed value is ``to_world · d_local``; pass that
    ``to_world`` (3×3 or 4×4, numpy or anything ``np.asarray`` reads) as ``emitter_to_world`` and
    it is undone first."""
    a = _as_directions(d_local, "d_local")
    if emitter_to_world is not None:
        m = np.asarray(emitter_to_world, dtype=np.float64)
        if m.shape not in {(3, 3), (4, 4)}:
            raise ValueError(f"emitter_to_world must be 3x3 or 4x4, got {m.shape}")
        a = np.linalg.solve(m[:3, :3], a.reshape(-1, 3).T).T.reshape(a.shape)
    return a @ TIME_MODE_LOCAL_TO_WORLD.T


# --------------------------------------------------------------------------------------------
# Solar position
# --------------------------------------------------------------------------------------------


class SunBelowHorizon(ValueError):
    """The sun is below the horizon (true elevation ≤ 0) at the requested site and time.

    Attributes: ``elevation_deg`` (true, unrefracted), ``apparent_elevation_deg``, ``time_utc``."""

    def __init__(self, elevation_deg: float, apparent_elevation_deg: float, time_utc, site=None):
        self.elevation_deg = float(elevation_deg)
        self.apparent_elevation_deg = float(apparent_elevation_deg)
        self.time_utc = time_utc
        where = (
            f" at ({site.latitude_deg:.4f}°, {site.longitude_deg:.4f}°)" if site is not None else ""
        )
        super().__init__(
            f"sun below the horizon{where} at {time_utc}: elevation {self.elevation_deg:.3f}° "
            f"(apparent {self.apparent_elevation_deg:.3f}°)"
        )


@dataclass(frozen=True, eq=False)
class SunPosition:
    """Where the sun is for one site and instant.

    * ``time_utc`` — tz-aware UTC ``pandas.Timestamp``.
    * ``elevation_deg`` — true (unrefracted, topocentric) elevation, degrees.
    * ``apparent_elevation_deg`` — with SPA's refraction correction, degrees.
    * ``azimuth_deg`` — degrees clockwise from north, [0, 360).
    * ``direction`` — (3,) float64 unit vector to the sun in the world frame, from the *true*
      elevation; read-only. Present also at night (it then points below the horizon).
    * ``above_horizon`` — ``elevation_deg > 0`` (the true elevation decides, so that it is
      equivalent to ``direction[1] > 0``; see the module docstring)."""

    time_utc: pd.Timestamp
    elevation_deg: float
    apparent_elevation_deg: float
    azimuth_deg: float
    direction: np.ndarray
    above_horizon: bool

    @property
    def apparent_above_horizon(self) -> bool:
        """Whether the centre of the sun's disc is visible above a flat horizon (refraction
        included): ``apparent_elevation_deg > 0``."""
        return self.apparent_elevation_deg > 0.0

    @property
    def zenith_deg(self) -> float:
        """True zenith angle, 90° − elevation."""
        return 90.0 - self.elevation_deg


@dataclass(frozen=True, eq=False)
class SunPositions:
    """Vectorised :class:`SunPosition`: ``time_utc`` a UTC ``DatetimeIndex`` (n,), angles (n,)
    float64 degrees, ``direction`` (n, 3) float64, ``above_horizon`` (n,) bool (true elevation
    > 0). Arrays are read-only. ``positions[i]`` gives the :class:`SunPosition` of one time."""

    time_utc: pd.DatetimeIndex
    elevation_deg: np.ndarray
    apparent_elevation_deg: np.ndarray
    azimuth_deg: np.ndarray
    direction: np.ndarray
    above_horizon: np.ndarray

    def __len__(self) -> int:
        return len(self.time_utc)

    def __getitem__(self, i: int) -> SunPosition:
        d = self.direction[i].copy()
        d.setflags(write=False)
        return SunPosition(
            time_utc=self.time_utc[i],
            elevation_deg=float(self.elevation_deg[i]),
            apparent_elevation_deg=float(self.apparent_elevation_deg[i]),
            azimuth_deg=float(self.azimuth_deg[i]),
            direction=d,
            above_horizon=bool(self.above_horizon[i]),
        )


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a)
    a.setflags(write=False)
    return a


def sun_positions(
    site: Site, times, *, pressure_pa: float | None = None, temperature_c: float = 12.0
) -> SunPositions:
    """Solar positions for many times at one site (NREL SPA via pvlib, ``method='nrel_numpy'``).

    ``times``: a ``pandas.DatetimeIndex`` or an iterable of anything :func:`parse_time` accepts
    (naive times are local time in ``site.timezone``). ``pressure_pa`` (Pa; default from
    ``site.altitude_m``) and ``temperature_c`` (°C) only affect the refraction correction, i.e.
    ``apparent_elevation_deg``. Reference: Reda & Andreas (2004), Solar Energy 76(5), 577–589."""
    if not isinstance(site, Site):
        raise TypeError(f"site must be a Site, got {type(site).__name__}")
    idx = _parse_times(times, site)
    if len(idx) == 0:
        empty = np.zeros(0)
        return SunPositions(
            idx,
            _readonly(empty),
            _readonly(empty.copy()),
            _readonly(empty.copy()),
            _readonly(np.zeros((0, 3))),
            _readonly(np.zeros(0, dtype=bool)),
        )
    import pvlib  # imported lazily: pvlib is slow to import

    kwargs = {} if pressure_pa is None else {"pressure": _real("pressure_pa", pressure_pa)}
    sp = pvlib.solarposition.get_solarposition(
        idx,
        site.latitude_deg,
        site.longitude_deg,
        altitude=site.altitude_m,
        method="nrel_numpy",
        temperature=_real("temperature_c", temperature_c),
        **kwargs,
    )
    el = sp["elevation"].to_numpy(dtype=np.float64)
    app = sp["apparent_elevation"].to_numpy(dtype=np.float64)
    az = sp["azimuth"].to_numpy(dtype=np.float64) % 360.0
    d = direction_from_angles(el, az)
    return SunPositions(
        time_utc=idx,
        elevation_deg=_readonly(el),
        apparent_elevation_deg=_readonly(app),
        azimuth_deg=_readonly(az),
        direction=_readonly(d),
        above_horizon=_readonly(el > 0.0),
    )


def sun_position(site: Site, time: TimeLike, **kwargs) -> SunPosition:
    """Solar position at one site and time (see :func:`sun_positions` for the keyword options
    and :func:`parse_time` for how ``time`` is read)."""
    return sun_positions(site, [parse_time(time, site)], **kwargs)[0]


def first_beyond(positions: SunPositions, l, threshold_deg: float) -> SunPosition | None:
    """The first of ``positions`` (in time order) more than ``threshold_deg`` from the unit
    direction ``l`` ``(3,)``; None when none is, or the first that is has the sun below the
    horizon."""
    cos_t = np.cos(np.radians(threshold_deg))
    out = np.flatnonzero(positions.direction @ np.asarray(l, np.float64) < cos_t)
    if len(out) == 0 or not positions.above_horizon[out[0]]:
        return None
    return positions[int(out[0])]


def frame_suns(site: Site, start: pd.Timestamp, step: pd.Timedelta, n: int) -> SunPositions:
    """The solar positions of the frames ``start + m·step``, ``m = 1 … n``."""
    return sun_positions(site, pd.DatetimeIndex(start + step * np.arange(1, int(n) + 1)))


def sun_beyond(
    site: Site,
    start: pd.Timestamp,
    step: pd.Timedelta,
    l,
    threshold_deg: float,
    *,
    max_frames: int = 4096,
) -> SunPosition | None:
    """The sun of the first frame ``start + m·step`` (``m = 1 … max_frames``) more than
    ``threshold_deg`` from the unit direction ``l`` ``(3,)``: where maps cached for ``l`` will
    next be recomputed in a sequence at that cadence. None when no frame in that span leaves,
    or the first that does has the sun below the horizon."""
    return first_beyond(frame_suns(site, start, step, max_frames), l, threshold_deg)


def sun_direction(site: Site, time: TimeLike, **kwargs) -> np.ndarray:
    """Unit (3,) float64 world vector to the sun (from the true elevation).

    Raises :class:`SunBelowHorizon` (a ``ValueError``, elevation in the message and as
    ``.elevation_deg``) when the true elevation is ≤ 0 — a sun below the horizon is reported as
    such, not as a direction. Use :func:`sun_position` for the geometric direction at night."""
    pos = sun_position(site, time, **kwargs)
    if not pos.above_horizon:
        raise SunBelowHorizon(pos.elevation_deg, pos.apparent_elevation_deg, pos.time_utc, site)
    return np.array(pos.direction)


def sunsky_time_params(site: Site, time: TimeLike) -> dict:
    """The time-mode parameters of Mitsuba's ``sunsky`` emitter for ``site`` at ``time``.

    Returns ``latitude``, ``longitude`` (degrees, east positive), ``timezone`` (the site's UTC
    offset in hours *at that instant*, DST included), and the local clock date-time ``year``,
    ``month``, ``day`` (int), ``hour``, ``minute``, ``second`` (float) — consistent with Mitsuba's
    ``UT = hour − timezone``. Plain numbers; no Mitsuba import."""
    t = parse_time(time, site)
    local = t.tz_convert(site.zone)
    offset = local.utcoffset()
    return {
        "latitude": site.latitude_deg,
        "longitude": site.longitude_deg,
        "timezone": offset.total_seconds() / 3600.0,
        "year": int(local.year),
        "month": int(local.month),
        "day": int(local.day),
        "hour": float(local.hour),
        "minute": float(local.minute),
        "second": float(local.second) + local.microsecond * 1e-6,
    }
