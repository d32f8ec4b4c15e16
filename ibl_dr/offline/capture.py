"""The scene's HDR capture as the world-frame equirect radiance map the pipeline works in.

The file (EXR single- or multi-part, or Radiance ``.hdr``: :mod:`ibl_dr.core.hdr`) is resampled
to ``capture.resolution`` by solid-angle area averaging and turned by its heading
(:func:`ibl_dr.core.envmap.resample_equirect`: flux conserved). The heading is
``capture.north_deg`` (the azimuth its column u = 0 looks at), or, with ``north_deg = "sun"``,
fitted from the sun visible in the capture against the solar model at the capture time: the
heading that puts the detected sun at the model's azimuth; an elevation mismatch over
:data:`MAX_ELEVATION_MISMATCH_DEG` is an error naming the likely causes (time, time zone, site).
A numeric heading the capture's clear sun contradicts by over :data:`MAX_AZIMUTH_MISMATCH_DEG` is
an error giving the heading that fits. docs/OWN_DATA.md, "The capture".
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ibl_dr.core.envmap import resample_equirect
from ibl_dr.core.exr import PixelReport
from ibl_dr.core.hdr import read_hdr_with_report
from ibl_dr.offline.capture_sun import SunDetection, detect_sun
from ibl_dr.scene.spec import Scene, SceneError
from ibl_dr.scene.sun import SunPosition, sun_position

#: The largest elevation gap (degrees) between the capture's sun and the solar model that a
#: heading fit accepts: a level capture's sun is found to 0.3–0.5° (docs/SKIES.md, section 5);
#: 2° is four times that, and 8 minutes of time near sunrise.
MAX_ELEVATION_MISMATCH_DEG = 2.0

#: The largest azimuth gap (degrees) between a clear sun in the capture, turned by a numeric
#: ``north_deg``, and the solar model, before the heading is called contradictory.
MAX_AZIMUTH_MISMATCH_DEG = 3.0


@dataclass(frozen=True)
class CaptureMap:
    """``L`` ``(H, W, 3)`` float32 world-frame radiance (capture's unit); ``pixels`` the file's
    pixel report; ``source`` which pixels (``"RGBE"``, an EXR part/layer); ``file_size``
    ``(W, H)`` of the file; ``north_deg`` the heading applied and ``north_source`` ``"scene"`` or
    ``"sun"``; ``heading_fit`` the sun-based fit (a JSON-ready dict) when one was made."""

    L: np.ndarray
    pixels: PixelReport
    source: str
    file_size: tuple[int, int]
    north_deg: float
    north_source: str
    heading_fit: dict | None

    def to_json(self) -> dict:
        return {
            "negative_values_repaired": self.pixels.n_negative,
            "shape": list(self.L.shape[:2]),
            "file_size": list(self.file_size),
            "source": self.source,
            "north_deg": self.north_deg,
            "north_source": self.north_source,
            "heading_fit": self.heading_fit,
        }


def _working_size(scene: Scene, file_size: tuple[int, int]) -> tuple[int, int]:
    W, H = file_size
    if W != 2 * H:
        raise SceneError(f"{scene.capture.file}: {W}×{H} is not a 2:1 equirect map")
    return tuple(scene.capture.resolution) if scene.capture.resolution else (W, H)


def _angle_diff(a: float, b: float) -> float:
    """``a − b`` in degrees, wrapped to (−180, 180]."""
    return float((a - b + 180.0) % 360.0 - 180.0)


def _elevation_gap(det: SunDetection, sp: SunPosition) -> float:
    """The capture's sun elevation against the model's, true or refracted (a photograph sees
    the refracted sun, a Mitsuba render the true one): the smaller gap."""
    return min(
        (det.elevation_deg - e for e in (sp.elevation_deg, sp.apparent_elevation_deg)), key=abs
    )


def _where(scene: Scene) -> str:
    s = scene.site
    return (f"capture.time {scene.capture.time.isoformat()} UTC at {s.latitude_deg:.4f}, "
            f"{s.longitude_deg:.4f} (site.timezone {s.timezone})")  # fmt: skip


def heading_from_sun(scene: Scene, L_file: np.ndarray) -> dict:
    """The heading (``north_deg``) that turns the sun detected in ``L_file`` (the file's map,
    u = 0 as stored) onto the solar model's azimuth at the capture time, with the evidence;
    :class:`SceneError` when there is no sun to fit or its elevation contradicts the model."""
    key = f'{scene.file}: capture.north_deg = "sun"'
    sp = sun_position(scene.site, scene.capture.time)
    if not sp.above_horizon:
        raise SceneError(
            f"{key}: the sun is below the horizon (elevation {sp.elevation_deg:.2f}°) at "
            f"{_where(scene)}; check the time and its zone"
        )
    det = detect_sun(L_file, name=str(scene.capture.file))
    if not det.sun_visible:
        raise SceneError(f"{key}: no sun visible in {scene.capture.file.name} ({det.reason}); "
                         "give capture.north_deg in degrees")  # fmt: skip
    gap = _elevation_gap(det, sp)
    if abs(gap) > MAX_ELEVATION_MISMATCH_DEG:
        raise SceneError(
            f"{key}: the capture's sun stands at {det.elevation_deg:.2f}° elevation, the solar "
            f"model's at {sp.elevation_deg:.2f}° for {_where(scene)}: {gap:+.2f}° apart (> "
            f"{MAX_ELEVATION_MISMATCH_DEG:g}°); a wrong capture.time, time zone or site is the "
            "likely cause (or a capture that is not level)"
        )
    return {
        "north_deg": float((sp.azimuth_deg - det.azimuth_deg) % 360.0),
        "model_azimuth_deg": sp.azimuth_deg,
        "model_elevation_deg": sp.elevation_deg,
        "capture_azimuth_deg": det.azimuth_deg,
        "capture_elevation_deg": det.elevation_deg,
        "elevation_residual_deg": gap,
        "sun_kind": det.kind,
    }


def check_heading(scene: Scene, L_world: np.ndarray, north_deg: float) -> dict | None:
    """A numeric heading against the sun of the capture turned by it (``L_world``): ``None``
    when there is no clear sun at the model's elevation to judge by, else the comparison;
    :class:`SceneError` when that sun misses the model's azimuth by over
    :data:`MAX_AZIMUTH_MISMATCH_DEG`."""
    sp = sun_position(scene.site, scene.capture.time)
    det = detect_sun(L_world, name=str(scene.capture.file))
    if not (sp.above_horizon and det.sun_visible and det.kind == "disc"):
        return None
    if abs(_elevation_gap(det, sp)) > MAX_ELEVATION_MISMATCH_DEG:
        return None  # not evidently the sun the model means: no verdict on the heading
    off = _angle_diff(det.azimuth_deg, sp.azimuth_deg)
    fit = (north_deg - off) % 360.0
    if abs(off) > MAX_AZIMUTH_MISMATCH_DEG and det.elevation_deg < 85.0:
        raise SceneError(
            f"{scene.file}: capture.north_deg = {north_deg:g} puts the capture's sun at azimuth "
            f"{det.azimuth_deg:.2f}°, the solar model's is "
            f"{sp.azimuth_deg:.2f}° for {_where(scene)}: {off:+.2f}° off; north_deg = "
            f'{fit:.2f} (or "sun") fits the sun'
        )
    return {"sun_fit_north_deg": float(fit), "north_minus_fit_deg": off}


def read_capture(scene: Scene) -> CaptureMap:
    """The capture as the world-frame working map (module docstring): negatives (lossy
    compression ringing) repaired to 0 and counted, NaN/inf an error naming the file."""
    L, pixels, source = read_hdr_with_report(scene.capture.file, nonfinite="raise",
                                             negative="repair")  # fmt: skip
    H, W = L.shape[:2]
    size = _working_size(scene, (W, H))

    def world(north: float) -> np.ndarray:
        if size == (W, H) and north % 360.0 == 0:
            return L
        return resample_equirect(L, size, north_deg=north)

    if scene.capture.north_deg is None:
        fit = heading_from_sun(scene, world(0.0))
        north, how = fit["north_deg"], "sun"
        L_world = world(north)
    else:
        north, how = scene.capture.north_deg, "scene"
        L_world = world(north)
        fit = check_heading(scene, L_world, north)
    return CaptureMap(L_world, pixels, source, (W, H), float(north), how, fit)
