"""Sky sources for the test world: the lighting of synthetic captures, frames and references.

Three kinds, one interface (``l``, ``sun_scale``, ``sky_scale``, :meth:`emitter`,
:meth:`lighting`, :meth:`key`):

* :class:`ibl_dr.evaluate.frames.SkyState` — Mitsuba's Hosek–Wilkie ``sunsky`` (Hosek & Wilkie
  2012), baked into an ``envmap`` and the sun disc.
* :class:`HdriSky` — a real captured HDR sky from a file: its sun found
  (:func:`ibl_dr.offline.capture_sun.detect_sun`) and taken out
  (:func:`ibl_dr.offline.sun_removal.remove_sun`), the rest (above the horizon) an
  importance-sampled ``envmap`` rotated by ``heading_deg``, and the sun a disc emitter of irradiance
  ``sun_irradiance`` at the solar-model direction ``l``.
* :class:`CieSky` — the CIE standard
  general sky (CIE S 011/E:2003 = ISO 15469:2004; Darula & Kittler 2002), 15 relative luminance
  distributions from overcast (type 1) to clear (12–15), coloured by an RGB horizontal irradiance,
  with an optional sun disc.

The sun disc (every kind; :func:`ibl_dr.mitsuba.build.sun_disc_dict`) is a Mitsuba ``disk`` area
emitter far away of angular radius :data:`ibl_dr.core.conventions.SUN_RADIUS_DEG` and uniform
radiance ``Pd / (π sin² r)``, so its irradiance at normal incidence is exactly ``Pd``; it is
visible to camera rays (a capture shows it) and sampled by Mitsuba's emitter sampling. Truths
(docs/CONVENTIONS.md): ``Pa`` the horizontal irradiance of the sky part, ``Pd`` the disc's.
Maps are ``(H, W, 3)`` linear radiance in our equirect layout.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ibl_dr.core.conventions import pixel_directions
from ibl_dr.core.envmap import rotate_azimuth
from ibl_dr.core.hdr import read_hdr_with_report
from ibl_dr.evaluate.frames import SkyState, true_lighting
from ibl_dr.mitsuba import wrappers as R
from ibl_dr.mitsuba.build import sun_disc_dict
from ibl_dr.offline.capture_sun import detect_sun
from ibl_dr.offline.cie import CIE_HEIGHT, CIE_TYPES, cie_sky_map
from ibl_dr.offline.sky import horizontal_sky_irradiance
from ibl_dr.offline.sun_removal import remove_sun
from ibl_dr.scene.sun import sun_position
from ibl_dr.scene.weather import direct_to_diffuse

SKY_KINDS = ("sunsky", "hdri", "cie")


def _unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v)


def _azimuth_deg(d) -> float:
    """Azimuth (degrees clockwise from north, [0, 360)) of a world direction."""
    d = np.asarray(d, dtype=np.float64)
    return float(np.degrees(np.arctan2(d[0], -d[2])) % 360.0)


def _horizontal_irradiance(L: np.ndarray) -> np.ndarray:

    return horizontal_sky_irradiance(L)


# --------------------------------------------------------------------------- sun disc


def _lights(sky: dict | None, sun: dict | None) -> dict:
    """Scene entries ``{"sky": …, "sun_disc": …}`` of the parts that are on."""
    return {k: v for k, v in (("sky", sky), ("sun_disc", sun)) if v is not None}


# --------------------------------------------------------------------------- HDR sky


@dataclass(frozen=True)
class HdriMap:
    """A captured sky prepared as a light (:func:`hdri_sky_map`): ``sky`` ``(H, W, 3)`` the map
    with its sun taken out and zero below the horizon (map frame: ``u = 0`` is the map's own
    north); ``detection`` the :class:`ibl_dr.offline.capture_sun.SunDetection` of the file; ``Pa``
    its horizontal irradiance (RGB); ``repaired_negatives`` (lossy-compression ringing set to 0)."""

    sky: np.ndarray
    detection: object
    Pa: np.ndarray
    repaired_negatives: int


@functools.lru_cache(maxsize=8)
def _hdri_sky_map(path: str, mtime_ns: int) -> HdriMap:

    L, rep, _ = read_hdr_with_report(path, negative="repair")
    L = L.astype(np.float64)
    det = detect_sun(L)
    sky = remove_sun(L, det, name=path).astype(np.float64) if det.sun_visible else L
    H, W, _ = sky.shape
    sky = np.where(pixel_directions(H, W)[..., 1:2] > 0, sky, 0.0)
    sky.setflags(write=False)
    Pa = _horizontal_irradiance(sky)
    return HdriMap(sky=sky, detection=det, Pa=Pa, repaired_negatives=rep.n_negative)


def hdri_sky_map(path) -> HdriMap:
    """The :class:`HdriMap` of an equirect HDR file (cached per file and modification time).
    Negative texels (DWA compression ringing) are set to 0 and counted, never kept: a light of
    negative radiance is not physical."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"{p}: no such HDR sky file")
    return _hdri_sky_map(str(p.resolve()), p.stat().st_mtime_ns)


@dataclass(frozen=True)
class HdriSky:
    """A real HDR sky (module docstring) with its sun at ``l``.

    ``file``: the equirect HDR capture; ``heading_deg``: world azimuth (clockwise from north) of
    the map's column ``u = 0``; ``sun_irradiance``: the disc's RGB normal irradiance at
    ``sun_scale = 1`` (measured from the file's sun, or from a model when it is clipped:
    :func:`clear_sky_sun_irradiance`); ``sun_scale``, ``sky_scale`` scale the two parts (a
    cloud over the sun; overcast: ``sun_scale = 0``)."""

    file: str
    heading_deg: float
    l: tuple[float, float, float]
    sun_irradiance: tuple[float, float, float] = (0.0, 0.0, 0.0)
    sun_scale: float = 1.0
    sky_scale: float = 1.0
    kind: str = "hdri"

    def __post_init__(self):
        if not np.any(np.asarray(self.sun_irradiance) > 0):  # no sun: nothing to scale
            object.__setattr__(self, "sun_scale", 0.0)

    @property
    def map(self) -> HdriMap:
        return hdri_sky_map(self.file)

    def sky_map(self) -> np.ndarray:
        """The sky part in the world frame ``(H, W, 3)`` at the file's resolution (rotated by
        ``heading_deg``), times ``sky_scale``."""
        return self.sky_scale * rotate_azimuth(self.map.sky, self.heading_deg)

    def emitter(self, *, sun: bool = True, sky: bool = True) -> dict:
        """Mitsuba scene entries (``{"sky": envmap, "sun_disc": disk}``) of the parts asked for."""

        mi = R.mi()
        sky_d = sun_d = None
        if sky and self.sky_scale > 0:
            sky_d = R.envmap_emitter_dict(self.map.sky.astype(np.float32), scale=self.sky_scale)
            # rotate_y(−h) moves azimuth φ to φ + h (tests/test_skies.py)
            sky_d["to_world"] = mi.ScalarTransform4f().rotate([0.0, 1.0, 0.0], -self.heading_deg)
        if sun and self.sun_scale > 0 and np.any(np.asarray(self.sun_irradiance) > 0):
            sun_d = sun_disc_dict(self.l, self.sun_scale * np.asarray(self.sun_irradiance))
        return _lights(sky_d, sun_d)

    def lighting(self, *, height: int | None = None) -> dict:
        """``{"Pa": (3,), "Pd": (3,)}``: the sky part's horizontal irradiance (at the file's
        resolution; ``height`` is not used) and the disc's."""
        return {
            "Pa": self.sky_scale * self.map.Pa,
            "Pd": self.sun_scale * np.asarray(self.sun_irradiance, dtype=np.float64),
        }

    def key(self) -> tuple:
        """What the rendered light depends on (for cache digests)."""
        p = Path(self.file)
        digest = hashlib.sha1(p.read_bytes()).hexdigest()[:16] if p.is_file() else self.file
        return ("hdri", digest, round(self.heading_deg, 9), _r9(self.l),
                _r9(self.sun_irradiance), self.sun_scale, self.sky_scale)  # fmt: skip


def _r9(x) -> tuple:
    return tuple(round(float(v), 9) for v in x)


# --------------------------------------------------------------------------- CIE sky


@dataclass(frozen=True)
class CieSky:
    """A CIE standard general sky of ``sky_type`` (1…15) for the sun at ``l``, horizontal sky
    irradiance ``Pa`` (RGB) at ``sky_scale = 1``, and a sun disc of ``sun_irradiance`` (zero: no
    sun, as the overcast types have)."""

    sky_type: int
    l: tuple[float, float, float]
    Pa: tuple[float, float, float]
    sun_irradiance: tuple[float, float, float] = (0.0, 0.0, 0.0)
    sun_scale: float = 1.0
    sky_scale: float = 1.0
    kind: str = "cie"

    def __post_init__(self):
        if self.sky_type not in CIE_TYPES:
            raise ValueError(f"CIE sky type must be one of 1…15, got {self.sky_type!r}")
        if not np.any(np.asarray(self.sun_irradiance) > 0):
            object.__setattr__(self, "sun_scale", 0.0)

    def sky_map(self, height: int = CIE_HEIGHT) -> np.ndarray:
        return self.sky_scale * cie_sky_map(self.sky_type, self.l, self.Pa, height=height)

    def emitter(self, *, sun: bool = True, sky: bool = True) -> dict:

        sky_d = sun_d = None
        if sky and self.sky_scale > 0:
            sky_d = R.envmap_emitter_dict(self.sky_map().astype(np.float32))
        if sun and self.sun_scale > 0:
            sun_d = sun_disc_dict(self.l, self.sun_scale * np.asarray(self.sun_irradiance))
        return _lights(sky_d, sun_d)

    def lighting(self, *, height: int | None = None) -> dict:
        """``{"Pa": (3,), "Pd": (3,)}``, exact (``height`` is not used)."""
        return {
            "Pa": self.sky_scale * np.asarray(self.Pa, dtype=np.float64),
            "Pd": self.sun_scale * np.asarray(self.sun_irradiance, dtype=np.float64),
        }

    def key(self) -> tuple:
        return ("cie", self.sky_type, _r9(self.l), _r9(self.Pa), _r9(self.sun_irradiance),
                self.sun_scale, self.sky_scale)  # fmt: skip


# --------------------------------------------------------------------------- sun models


def clipped_sun_irradiance(elevation_deg: float, Pa_rgb, sun_rgb) -> tuple[np.ndarray, dict]:
    """RGB normal irradiance of a sun that its capture cannot measure (clipped) and how it was
    made: its luminance the measured sky's (the luminance of the horizontal irradiance
    ``Pa_rgb``) times the median DNI/DHI of clear hours at that elevation in real typical-year
    weather data (:func:`ibl_dr.scene.weather.direct_to_diffuse`); its chromaticity that of
    ``sun_rgb`` (the beam's colour, e.g. :func:`sunsky_sun_colour` at that elevation).

    Why measured weather rather than a clear-sky model: the Ineichen–Perez model (pvlib) at
    11° elevation gives DNI/DHI = 15–47 depending on its Linke turbidity, the measured clear
    hours 13–14 (docs/SKIES.md)."""

    ratio, hours = direct_to_diffuse(elevation_deg)
    Y = np.array([0.2126, 0.7152, 0.0722])
    sun = np.asarray(sun_rgb, dtype=np.float64)
    Pd = ratio * float(Y @ np.asarray(Pa_rgb, dtype=np.float64)) * sun / float(Y @ sun)
    return Pd, {"direct_to_diffuse": ratio, "clear_hours": hours, "model": "tmy3_clear_hours"}


def sunsky_sun_colour(l, *, turbidity: float = 3.0) -> np.ndarray:
    """RGB normal irradiance (arbitrary scale, luminance 1) of Mitsuba's ``sunsky`` sun at
    ``l``: the colour of a clear-sky beam at that elevation."""

    Pd = true_lighting(SkyState(tuple(_unit(l)), turbidity=turbidity, sky_scale=0.0))["Pd"]
    return Pd / float(np.array([0.2126, 0.7152, 0.0722]) @ Pd)


# --------------------------------------------------------------------------- from a scene


def _truth_error(scene, key: str, msg: str) -> ValueError:
    return ValueError(f"{scene.file}: capture.truth.{key}: {msg}")


def sky_state(scene, l, *, sun_scale: float = 1.0, sky_scale: float = 1.0, sky: dict | None = None):
    """The lighting state with the sun at ``l`` of the sky that made ``scene``'s capture
    (``[capture.truth]``) — or of ``sky``, a table of the same keys (e.g. an overcast sky for
    one evaluation state). ``sky = "sunsky"`` (default): :class:`ibl_dr.evaluate.frames.SkyState`;
    ``"hdri"``: :class:`HdriSky` with ``file`` (relative to the scene folder), ``heading_deg``
    (at the capture time) and ``sun_irradiance``, the map turned with the sun's azimuth
    (``rotate_with_sun``, default true when the sky has a sun) so its circumsolar sky stays
    around the sun; ``"cie"``: :class:`CieSky` with ``type``, ``Pa`` and ``sun_irradiance``.
    ``match_Pa = true`` in ``sky`` scales that sky so its ``Pa`` luminance equals that of the
    scene's own sky at ``l`` (before ``sky_scale``): another sky of the same brightness."""
    truth = dict(scene.capture.truth or {}) if sky is None else dict(sky)
    st = _state(scene, truth, l, sun_scale, sky_scale)
    if sky is not None and truth.get("match_Pa"):
        Y = np.array([0.2126, 0.7152, 0.0722])
        base = _state(scene, dict(scene.capture.truth or {}), l, 1.0, 1.0).lighting()["Pa"]
        own = _state(scene, truth, l, 1.0, 1.0).lighting()["Pa"]
        k = float(Y @ base) / float(Y @ own)
        if isinstance(st, CieSky):
            st = dataclasses.replace(st, Pa=tuple(k * np.asarray(st.Pa)))
        else:
            st = dataclasses.replace(st, sky_scale=k * st.sky_scale)
    return st


def _state(scene, truth: dict, l, sun_scale: float, sky_scale: float):

    kind = truth.get("sky", "sunsky")
    if kind not in SKY_KINDS:
        raise _truth_error(scene, "sky", f"expected one of {SKY_KINDS}, got {kind!r}")
    l = tuple(float(x) for x in _unit(l))
    if kind == "sunsky":
        kw = {k: float(truth[k]) for k in ("turbidity", "ground_albedo") if k in truth}
        return SkyState(l, sun_scale=float(sun_scale), sky_scale=float(sky_scale), **kw)
    sun = tuple(float(x) for x in truth.get("sun_irradiance", (0.0, 0.0, 0.0)))
    if len(sun) != 3 or min(sun) < 0:
        raise _truth_error(scene, "sun_irradiance", f"expected 3 numbers ≥ 0, got {sun}")
    if kind == "cie":
        for k in ("type", "Pa"):
            if k not in truth:
                raise _truth_error(scene, k, "missing (needed for sky = 'cie')")
        return CieSky(int(truth["type"]), l, tuple(float(x) for x in truth["Pa"]), sun,
                      sun_scale=float(sun_scale), sky_scale=float(sky_scale))  # fmt: skip
    for k in ("file", "heading_deg"):
        if k not in truth:
            raise _truth_error(scene, k, "missing (needed for sky = 'hdri')")
    f = Path(truth["file"])
    f = f if f.is_absolute() else Path(scene.root) / f
    heading = float(truth["heading_deg"])
    if truth.get("rotate_with_sun", any(x > 0 for x in sun)):
        l0 = sun_position(scene.site, scene.capture.time).direction
        heading += _azimuth_deg(l) - _azimuth_deg(l0)
    return HdriSky(str(f), heading % 360.0, l, sun, sun_scale=float(sun_scale),
                   sky_scale=float(sky_scale))  # fmt: skip
