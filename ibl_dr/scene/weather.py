"""Sun and sky intensities driven by real weather: the clearness of a typical-year file.

A TMY3 file (NREL; pvlib ships ``703165TY.csv``, Sand Point AK, 55.3° N, and ``723170TYA.CSV``,
Greensboro NC) holds hourly measured-or-typical direct-normal (DNI) and diffuse-horizontal (DHI)
irradiance. The scene's site is elsewhere, so what is carried over is the *clearness* of the sky,
not its watts:

    k_b = DNI / DNI_clear,   k_d = DHI / DHI_clear

with the clear-sky irradiance of the Ineichen–Perez model (pvlib, Linke turbidity 3) at the
file's site, evaluated at the middle of each hour (TMY values are hour-ending means). A frame's
``sun_scale = k_b`` and ``sky_scale = k_d`` scale Mitsuba's clear ``sunsky``: a cloud over the
sun is ``k_b → 0`` with ``k_d > 1`` (the cloud brightens the diffuse sky).

The frame at the scene's site takes the clearness at the same *apparent solar time* on the same
day of the year (so a cloud at an hour after solar noon stays an hour after solar noon),
interpolated linearly between the hourly values. Hours whose clear-sky DNI is below
``min_clear_dni`` (sunrise, sunset: the ratio is noise) take the nearest reliable hour's value.

Reference: P. Ineichen and R. Perez, "A new airmass independent formulation for the Linke
turbidity coefficient", Solar Energy 73(3), 2002; S. Wilcox and W. Marion, "Users manual for
TMY3 data sets", NREL/TP-581-43156, 2008.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

#: The TMY3 files pvlib ships, by name.
PVLIB_TMY = ("703165TY.csv", "723170TYA.CSV")


def tmy_path(name: str | Path) -> Path:
    """A TMY3 file: one of :data:`PVLIB_TMY` (found in pvlib's data folder) or a path."""
    p = Path(name)
    if p.is_file():
        return p
    import pvlib

    q = Path(pvlib.__file__).parent / "data" / str(name)
    if q.is_file():
        return q
    raise FileNotFoundError(f"{name}: no such TMY3 file (pvlib ships {', '.join(PVLIB_TMY)})")


@dataclass(frozen=True)
class Clearness:
    """Hourly clearness of a TMY3 file: ``times`` (UTC, mid-hour), ``kb``, ``kd`` ``(8760,)``
    (NaN where the clear-sky DNI is below the threshold), the site's ``latitude_deg``,
    ``longitude_deg`` and ``name``, and the ``file``."""

    times: pd.DatetimeIndex
    kb: np.ndarray
    kd: np.ndarray
    latitude_deg: float
    longitude_deg: float
    name: str
    file: Path


def clearness(name: str | Path = PVLIB_TMY[0], *, min_clear_dni: float = 300.0) -> Clearness:
    """Read a TMY3 file (:func:`tmy_path`) and its hourly clearness (module docstring)."""
    import pvlib

    f = tmy_path(name)
    try:
        # a TMY takes each month from a different year: put them all in one non-leap year, or
        # a day of the year would mix two calendar days
        df, meta = pvlib.iotools.read_tmy3(f, coerce_year=2021, map_variables=True)
    except Exception as exc:  # pvlib raises whatever pandas does on a malformed file
        raise ValueError(f"{f}: not a readable TMY3 file ({exc})") from exc
    for col in ("dni", "dhi"):
        if col not in df.columns:
            raise ValueError(f"{f}: TMY3 file without a {col!r} column")
    mid = df.index - pd.Timedelta(minutes=30)
    loc = pvlib.location.Location(
        meta["latitude"], meta["longitude"], altitude=meta.get("altitude", 0.0)
    )
    cs = loc.get_clearsky(mid, model="ineichen", linke_turbidity=3.0)
    ok = cs["dni"].to_numpy() > min_clear_dni
    kb = np.where(ok, df["dni"].to_numpy() / np.maximum(cs["dni"].to_numpy(), 1e-9), np.nan)
    kd = np.where(ok, df["dhi"].to_numpy() / np.maximum(cs["dhi"].to_numpy(), 1e-9), np.nan)
    return Clearness(
        times=mid.tz_convert("UTC"),
        kb=kb,
        kd=kd,
        latitude_deg=float(meta["latitude"]),
        longitude_deg=float(meta["longitude"]),
        name=str(meta.get("Name", f.stem)).strip('"'),
        file=f,
    )


def _solar_time(times_utc: pd.DatetimeIndex, longitude_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """``(day of the year, hours since midnight)`` of apparent solar time at ``longitude_deg``
    (UTC + longitude/15 h + the equation of time, Spencer 1971)."""
    import pvlib

    t = pd.DatetimeIndex(times_utc).tz_convert("UTC").tz_localize(None)
    eot_min = np.asarray(pvlib.solarposition.equation_of_time_spencer71(t.day_of_year.to_numpy()))
    s = t + pd.to_timedelta(longitude_deg / 15.0 * 3600.0 + eot_min * 60.0, unit="s")
    return s.day_of_year.to_numpy(), (s - s.normalize()).total_seconds().to_numpy() / 3600.0


def passing_cloud_day(c: Clearness, *, days=(121, 243), min_hours: int = 10) -> int:
    """The day of the year (solar days at the file's site, within ``days``, default May–August)
    whose beam clearness varies most over its reliable hours (largest standard deviation of
    ``k_b``), among days with at least ``min_hours`` such hours and a mean ``k_b`` above 0.35
    (some sun)."""
    doy, _ = _solar_time(c.times, c.longitude_deg)
    best, best_std = None, -1.0
    for d in range(days[0], days[1] + 1):
        k = c.kb[(doy == d) & np.isfinite(c.kb)]
        if len(k) >= min_hours and k.mean() > 0.35 and k.std() > best_std:
            best, best_std = d, float(k.std())
    if best is None:
        raise ValueError(f"{c.file}: no day in {days} with {min_hours} reliable hours of sun")
    return best


def scales_at(c: Clearness, day_of_year: int, times_utc, longitude_deg: float):
    """``(sun_scale, sky_scale)`` ``(n,)`` for frames at ``times_utc`` at a site at
    ``longitude_deg``: the clearness of solar day ``day_of_year`` in the file at the same
    apparent solar time, linearly interpolated; unreliable hours take the nearest reliable
    one's value."""
    t = pd.DatetimeIndex(times_utc)
    if t.tz is None:
        raise ValueError("scales_at: frame times need a time zone (UTC)")
    doy, src_h = _solar_time(c.times, c.longitude_deg)
    sel = doy == int(day_of_year)
    if not sel.any():
        raise ValueError(f"{c.file}: no hours on day {day_of_year}")
    _, dst_h = _solar_time(t, longitude_deg)
    h = src_h[sel]
    order = np.argsort(h)
    if np.any(np.diff(h[order]) <= 0):
        raise ValueError(f"{c.file}: day {day_of_year} repeats an hour (not one calendar day)")
    out = []
    for k in (c.kb[sel][order], c.kd[sel][order]):
        ok = np.isfinite(k)
        if not ok.any():
            raise ValueError(f"{c.file}: day {day_of_year} has no reliable hour")
        out.append(np.interp(dst_h, h[order][ok], k[ok]))  # holds the end values outside
    return out[0], out[1]


def direct_to_diffuse(
    elevation_deg: float,
    *,
    files=PVLIB_TMY,
    half_width_deg: float = 3.0,
    min_clearness_index: float = 0.5,
) -> tuple[float, int]:
    """``(DNI/DHI, hours)``: the median direct-normal to diffuse-horizontal ratio of the clear
    hours (clearness index ``k_t = GHI / (E₀ sin el) ≥ min_clearness_index``) whose apparent
    solar elevation lies within ``half_width_deg`` of ``elevation_deg``, over the TMY3
    ``files`` (measured-or-typical hourly values; mid-hour sun positions). A measured answer to
    "how much stronger than its sky is a clear sun this high", for a capture whose sun is
    clipped (:func:`ibl_dr.evaluate.skies.clipped_sun_irradiance`)."""
    import pvlib

    ratios = []
    for name in files:
        f = tmy_path(name)
        df, meta = pvlib.iotools.read_tmy3(f, coerce_year=2021, map_variables=True)
        mid = df.index - pd.Timedelta(minutes=30)
        loc = pvlib.location.Location(meta["latitude"], meta["longitude"])
        el = loc.get_solarposition(mid)["apparent_elevation"].to_numpy()
        ghi, dni, dhi = (df[k].to_numpy(dtype=np.float64) for k in ("ghi", "dni", "dhi"))
        e0 = np.asarray(pvlib.irradiance.get_extra_radiation(mid), dtype=np.float64)
        kt = ghi / (e0 * np.sin(np.radians(np.maximum(el, 0.1))))
        near = np.abs(el - elevation_deg) <= half_width_deg
        sel = near & (dhi > 0) & (kt >= min_clearness_index)
        ratios.append(dni[sel] / dhi[sel])
    r = np.concatenate(ratios)
    if len(r) == 0:
        raise ValueError(
            f"no clear hour (k_t ≥ {min_clearness_index}) within {half_width_deg}° of "
            f"{elevation_deg:.2f}° elevation in {', '.join(map(str, files))}"
        )
    return float(np.median(r)), len(r)
