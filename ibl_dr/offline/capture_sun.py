"""Find the sun in an HDR equirect capture and measure it.

The paper's model (Jensen, Andersen & Madsen 2006) lights a point with the sky irradiance ``Pa``
and the sun's ``Pd`` along the sun vector ``l`` (docs/CONVENTIONS.md). A captured environment
map holds both: this module finds ``l`` and the sun's normal irradiance in the map, says whether
the capture's sun can be measured at all (clipped sensors); :mod:`ibl_dr.offline.sun_removal`
gives the map with the sun replaced by the sky around it.

All maps are ``(H, W, 3)`` linear radiance in the equirect layout of :mod:`ibl_dr.core.conventions`
(rows 0 and H − 1 on the poles, ``W = 2H``); texel directions and solid angles come from there.
Luminance is Rec.709 ``Y = 0.2126 R + 0.7152 G + 0.0722 B``. Everything inherits the capture's
unit; only ratios decide.

Method: aperture photometry on the sphere (every region a spherical cap,
:mod:`ibl_dr.offline.sphere`) — 1. candidate: the brightest texel at or above the horizon;
2. local sky: a ring median; 3. core: the half-maximum region; 4. direction: the excess-weighted
mean; 5. irradiance: the excess over a ring background. Then the decision rules (direct-to-diffuse
ratio, above the horizon, outdoors, compact, aureole) and the clipping tests (plateau, channel
inconsistency, half-float maximum). Each step, each threshold's reason and the known limits:
docs/SKIES.md, section 5 ("Finding the sun in a capture").
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from ibl_dr.core.envmap import check_radiance
from ibl_dr.core.exr import HALF_MAX
from ibl_dr.core.hdr import read_hdr_with_report
from ibl_dr.core.io import json_safe
from ibl_dr.offline.sphere import (
    TexelGrid,
    ring_median,
    smooth_sphere,
    unit_or_none,
    weighted_quantile,
)
from ibl_dr.scene.sun import angles_from_direction

__all__ = [
    "LUMA",
    "SunDetection",
    "detect_sun",
    "detect_sun_file",
    "sun_command",
]

#: Rec.709 luminance weights.
LUMA = np.array([0.2126, 0.7152, 0.0722])

#: Decision thresholds (docs/SKIES.md, section 5, gives the reasoning).
MIN_DIRECT_TO_DIFFUSE = 0.05
CLEAR_SUN_DIRECT_TO_DIFFUSE = 1.0
MIN_UP_DOWN_RATIO = 1.5
MIN_GLOW_CONTRAST = 2.5
GLOW_SIGMA_DEG = 2.0
GLOW_SEARCH_DEG = 10.0
CORE_SEARCH_DEG = 4.0
PLATEAU_NEAR = 0.02
PLATEAU_MIN_FRACTION = 0.25
PLATEAU_MIN_RESOLUTION = 2.5
CHANNEL_RATIO_LIMIT = 2.0
RINGING_FRACTION = 0.05
#: Below this many rows a texel is > 5.8° and the 5-texel search cap > 29°: no sun to resolve.
MIN_HEIGHT = 32


@dataclass(frozen=True, eq=False)
class SunDetection:
    """What :func:`detect_sun` found. Angles in degrees, directions world-frame unit vectors
    (+Y up, +X east, −Z north) pointing to the source, radiometric values in the capture's unit.

    Decision: ``sun_visible``; ``kind`` ``"disc"`` (a compact sun with a measurable beam),
    ``"aureole"`` (sun behind thin cloud: direction from the circumsolar glow) or ``"none"``;
    ``reason`` says why in words. ``direction`` (3,), ``elevation_deg``, ``azimuth_deg``
    (pvlib: clockwise from north), ``angular_radius_deg`` (half-maximum core radius; for a sun
    smaller than a texel, the texel's size) are ``None`` unless ``sun_visible``. ``clipped``:
    saturation detected in the source's core (``clipping_evidence`` lists which tests fired).
    ``irradiance``: RGB normal irradiance of the sun (``Pd``), ``None`` when clipped or not
    visible. ``is_outdoor`` / ``scene_kind``: the up/down irradiance test (or the caller's
    override).

    Diagnostics, always filled when the map has any light (else ``None``): ``candidate_direction``
    (the brightest source examined, visible or not), ``peak_radiance`` (RGB of its brightest
    texel), ``sky_background`` (RGB ring median around it), ``peak_to_sky_contrast`` (luminance
    excess of the peak over that sky), ``source_irradiance`` (RGB excess of the source, also when
    clipped: then a lower bound), ``direct_to_diffuse`` (``q``), ``sky_irradiance_horizontal``
    (luminance ``E_sky``), ``up_down_ratio``, ``glow_contrast``, ``channel_ratios`` (``k`` per
    channel), ``core_pixels``, ``region_pixels``, ``region_radius_deg`` (the cap
    :func:`remove_sun` fills), ``core_extended``, ``negative_fraction`` (negative texel energy in
    the region over its positive energy: compression ringing), ``shape`` (H, W) of the map,
    ``source_file`` and ``repaired_negatives`` (from :func:`detect_sun_file`)."""

    sun_visible: bool
    kind: str
    reason: str
    direction: np.ndarray | None
    elevation_deg: float | None
    azimuth_deg: float | None
    angular_radius_deg: float | None
    clipped: bool
    clipping_evidence: tuple[str, ...]
    irradiance: tuple[float, float, float] | None
    is_outdoor: bool
    scene_kind: str
    candidate_direction: np.ndarray | None = None
    peak_radiance: tuple[float, float, float] | None = None
    sky_background: tuple[float, float, float] | None = None
    peak_to_sky_contrast: float | None = None
    source_irradiance: tuple[float, float, float] | None = None
    direct_to_diffuse: float | None = None
    sky_irradiance_horizontal: float | None = None
    up_down_ratio: float | None = None
    glow_contrast: float | None = None
    channel_ratios: tuple[float, float, float] | None = None
    core_pixels: int = 0
    region_pixels: int = 0
    region_radius_deg: float | None = None
    core_extended: bool = False
    negative_fraction: float | None = None
    shape: tuple[int, int] | None = None
    source_file: str | None = None
    repaired_negatives: int | None = None

    def to_json(self) -> dict:
        """JSON-safe dict (lists, floats, ``None``; no NaN/inf) of every field."""
        return {k: json_safe(v) for k, v in asdict(self).items()}

    def summary(self) -> str:
        """A few human-readable lines."""
        lines = [f"sun visible: {'yes' if self.sun_visible else 'no'} ({self.kind})"]
        lines.append(f"reason: {self.reason}")
        if self.sun_visible:
            lines.append(
                f"direction: {np.round(self.direction, 5).tolist()}  elevation "
                f"{self.elevation_deg:.2f}°  azimuth {self.azimuth_deg:.2f}°  core radius "
                f"{self.angular_radius_deg:.2f}°"
            )
            if self.irradiance is None:
                lines.append("irradiance: not measurable (clipped)")
            else:
                lines.append("irradiance (RGB, normal incidence): " + _fmt3(self.irradiance))
        if self.clipped:
            lines.append("clipped: " + "; ".join(self.clipping_evidence))
        lines.append(
            f"scene: {self.scene_kind} (up/down irradiance {_fmt(self.up_down_ratio)}), "
            f"direct/diffuse {_fmt(self.direct_to_diffuse)}, peak/sky "
            f"{_fmt(self.peak_to_sky_contrast)}, glow {_fmt(self.glow_contrast)}"
        )
        if self.repaired_negatives is not None:
            lines.append(f"negative values repaired to 0 on reading: {self.repaired_negatives}")
        return "\n".join(lines)


# --------------------------------------------------------------------------- helpers


def _fmt(x) -> str:
    return "n/a" if x is None or not np.isfinite(x) else f"{x:.4g}"


def _fmt3(t) -> str:
    return "(" + ", ".join(f"{x:.4g}" for x in t) + ")"


def _t3(a) -> tuple[float, float, float]:
    a = np.asarray(a, dtype=np.float64)
    return (float(a[0]), float(a[1]), float(a[2]))


# --------------------------------------------------------------------------- photometry


@dataclass(frozen=True)
class _Source:
    direction: np.ndarray
    peak_rgb: np.ndarray
    background: np.ndarray
    contrast: float
    excess: np.ndarray
    core: np.ndarray
    core_pixels: int
    core_radius: float
    extended: bool
    region_radius: float
    region_pixels: int
    negative_fraction: float
    ratios: np.ndarray | None
    clipping: tuple[str, ...]


def _measure(L: np.ndarray, Y: np.ndarray, g: TexelGrid, p0: tuple[int, int]) -> _Source | None:
    """Aperture photometry of the source whose brightest texel is ``p0`` (steps 2–5 of
    docs/SKIES.md, section 5), or ``None`` when it does not rise above its ring."""
    r_s = max(math.radians(CORE_SEARCH_DEG), 5 * g.texel)
    # Centre: the brightest texel, or the middle of the texels within 2 % of it (a flat,
    # saturated top has no single brightest texel).
    top = (g.angle(g.d[p0]) <= r_s) & (Y >= (1.0 - PLATEAU_NEAR) * Y[p0])
    c0 = unit_or_none((g.dO[top][:, None] * g.d[top]).sum(axis=0))
    ang0 = g.angle(g.d[p0] if c0 is None else c0)
    above = bool(g.d[p0][1] > 0)
    b0 = ring_median(L, g, ang0, r_s, 2 * r_s, above)
    e = Y - float(b0 @ LUMA)
    e_peak = float(e[p0])
    if not (e_peak > 0):
        return None
    core = (ang0 <= r_s) & (e >= 0.5 * e_peak)
    reach = float(ang0[core].max())
    extended = reach > r_s - g.texel
    r_core = reach + 0.5 * g.texel
    support = (ang0 <= r_core + g.texel) & (e > 0)
    w = e[support] * g.dO[support]
    c = unit_or_none((w[:, None] * g.d[support]).sum(axis=0))
    if c is None:
        return None
    ang = g.angle(c)
    r_int = r_core + 2 * g.texel
    ringing = (L < -RINGING_FRACTION * float(L[p0].max())).any(axis=2)
    neg = ringing & (ang <= r_int + 4 * g.texel)
    if neg.any():
        r_int = max(r_int, float(ang[neg].max()) + 0.5 * g.texel)
    region = ang <= r_int
    b = ring_median(L, g, ang, r_int + g.texel, max(2 * r_int, r_int + 5 * g.texel), above)
    excess = ((L[region] - b) * g.dO[region][:, None]).sum(axis=0)
    pos = (np.maximum(L[region], 0) * g.dO[region][:, None]).sum()
    negf = float(-(np.minimum(L[region], 0) * g.dO[region][:, None]).sum() / pos) if pos else 0.0
    negf = max(0.0, negf)  # not −0.0
    core_exc = ((L[core] - b0) * g.dO[core][:, None]).sum(axis=0)
    ratios = core_exc / b0 if np.all(b0 > 0) else None
    return _Source(
        direction=c,
        peak_rgb=L[p0].copy(),
        background=b0,
        contrast=e_peak / float(b0 @ LUMA) if float(b0 @ LUMA) > 0 else float("inf"),
        excess=excess,
        core=core,
        core_pixels=int(core.sum()),
        core_radius=math.sqrt(float(g.dO[core].sum()) / math.pi),
        extended=bool(extended),
        region_radius=r_int,
        region_pixels=int(region.sum()),
        negative_fraction=negf,
        ratios=ratios,
        clipping=_clipping(L, core, ratios, g),
    )


def _clipping(
    L: np.ndarray, core: np.ndarray, ratios: np.ndarray | None, g: TexelGrid
) -> tuple[str, ...]:
    """Which saturation tests fire on the core (docs/SKIES.md, section 5, "Clipping")."""
    ev = []
    om_core = float(g.dO[core].sum())
    om_res = g.texel**2  # one resolution element: a texel's height squared
    for c, name in enumerate("RGB"):
        v = np.where(core, L[..., c], -np.inf)
        top = float(v.max())
        if not (top > 0):
            continue
        flat = v >= top * (1.0 - PLATEAU_NEAR)
        om_flat = float(g.dO[flat].sum())
        if om_flat >= PLATEAU_MIN_RESOLUTION * om_res and om_flat >= PLATEAU_MIN_FRACTION * om_core:
            ev.append(
                f"flat top in {name}: {int(flat.sum())} texels within 2 % of its maximum "
                f"{top:.6g}, {om_flat / om_res:.3g} resolution elements, "
                f"{100 * om_flat / om_core:.0f} % of the core"
            )
    if ratios is not None:
        kr, kg, kb = (float(x) for x in ratios)
        if kg > CHANNEL_RATIO_LIMIT * kr or kb > CHANNEL_RATIO_LIMIT * kg:
            ev.append(
                f"channel-inconsistent core: excess/sky per channel R {kr:.3g}, G {kg:.3g}, "
                f"B {kb:.3g} rises toward blue (a direct beam is never bluer than its sky)"
            )
    peak = float(np.where(core[..., None], L, -np.inf).max())
    # a half file's clipped texels read exactly 65504 (resampling keeps it to float rounding);
    # a float map's peak merely near it is no evidence
    if abs(peak - HALF_MAX) <= 1e-6 * HALF_MAX:
        ev.append(f"peak {peak:.6g} at the half-float maximum")
    return tuple(ev)


# --------------------------------------------------------------------------- detection


def _none(reason: str, outdoor: bool, **kw) -> SunDetection:
    return SunDetection(
        sun_visible=False,
        kind="none",
        reason=reason,
        direction=None,
        elevation_deg=None,
        azimuth_deg=None,
        angular_radius_deg=None,
        clipped=False,
        clipping_evidence=(),
        irradiance=None,
        is_outdoor=outdoor,
        scene_kind="outdoor" if outdoor else "indoor",
        **kw,
    )


def _up_down(Yp: np.ndarray, g: TexelGrid) -> tuple[float, float]:
    """``(E_up, E_up / E_down)``: the luminance irradiance of the upper hemisphere on a
    horizontal surface facing up, and its ratio to that of the lower hemisphere."""
    cos_up = g.d[..., 1]
    w_up = g.dO * np.maximum(cos_up, 0.0)
    e_up = float((Yp * w_up).sum())
    e_dn = float((Yp * g.dO * np.maximum(-cos_up, 0.0)).sum())
    ratio = e_up / e_dn if e_dn > 0 else (float("inf") if e_up > 0 else float("nan"))
    return e_up, ratio


def _glow(Yp: np.ndarray, g: TexelGrid, search: np.ndarray):
    """``(S, a0, contrast)``: the map blurred on the sphere (the ground masked), its brightest
    texel ``a0`` at or above the horizon and that peak over the sky's 75th percentile."""
    upper = g.d[..., 1] > 0
    sky_p75 = weighted_quantile(Yp[upper], g.dO[upper], 0.75)
    S = smooth_sphere(np.where(search, Yp, 0.0), g, GLOW_SIGMA_DEG)  # no glow from the ground
    a0 = np.unravel_index(np.argmax(np.where(search, S, -np.inf)), S.shape)
    return S, a0, float(S[a0]) / sky_p75 if sky_p75 > 0 else float("inf")


def _aureole(L, Y, g, search, a0, p0, src, why: str, glow: float, min_glow: float, horizon):
    """``(src, kind, why)`` after the aureole rule: the brightest core within
    ``GLOW_SEARCH_DEG`` of the glow's peak, measured; unchanged (``"none"``) without one."""
    near = search & (g.angle(g.d[a0]) <= math.radians(GLOW_SEARCH_DEG))
    p1 = np.unravel_index(np.argmax(np.where(near, Y, -np.inf)), Y.shape)
    src1 = src if p1 == p0 else _measure(L, Y, g, p1)
    if src1 is None or not src1.direction[1] >= horizon:
        return src, "none", why
    if src1.clipping and not src1.extended:
        return (
            src1,
            "disc",
            (
                f"a saturated compact core in a circumsolar glow {glow:.3g}× the sky's 75th "
                f"percentile: an over-exposed sun ({why})"
            ),
        )
    return (
        src1,
        "aureole",
        (
            f"no compact disc ({why}), but a circumsolar glow {glow:.3g}× the sky's 75th "
            f"percentile (≥ {min_glow:g}): sun behind thin cloud or haze, "
            "direction from the glow's brightest core"
        ),
    )


def _diagnostics(src: _Source, base: dict, e_up: float) -> dict:
    """The :class:`SunDetection` diagnostics of a measured source."""
    q, e_sky = _direct_to_diffuse(src, e_up)
    return dict(
        base,
        candidate_direction=src.direction.copy(),
        peak_radiance=_t3(src.peak_rgb),
        sky_background=_t3(src.background),
        peak_to_sky_contrast=src.contrast,
        source_irradiance=_t3(src.excess),
        direct_to_diffuse=q,
        sky_irradiance_horizontal=e_sky,
        channel_ratios=None if src.ratios is None else _t3(src.ratios),
        core_pixels=src.core_pixels,
        region_pixels=src.region_pixels,
        region_radius_deg=math.degrees(src.region_radius),
        core_extended=src.extended,
        negative_fraction=src.negative_fraction,
    )


def _visible(src: _Source, kind: str, why: str, is_out: bool, diag: dict) -> SunDetection:
    """The :class:`SunDetection` of a sun found (``kind`` ``"disc"`` or ``"aureole"``)."""
    clipped = bool(src.clipping)
    if clipped:
        why += "; clipped: irradiance not measurable"
    el, az = angles_from_direction(src.direction)
    d = src.direction.copy()
    d.setflags(write=False)
    return SunDetection(
        sun_visible=True,
        kind=kind,
        reason=why,
        direction=d,
        elevation_deg=float(el),
        azimuth_deg=float(az),
        angular_radius_deg=math.degrees(src.core_radius),
        clipped=clipped,
        clipping_evidence=src.clipping,
        irradiance=None if clipped else _t3(src.excess),
        is_outdoor=is_out,
        scene_kind="outdoor" if is_out else "indoor",
        **diag,
    )


def detect_sun(
    L: np.ndarray,
    *,
    outdoor: bool | None = None,
    min_direct_to_diffuse: float = MIN_DIRECT_TO_DIFFUSE,
    min_glow_contrast: float = MIN_GLOW_CONTRAST,
    name: str = "L",
) -> SunDetection:
    """Detect and measure the sun in an equirect radiance map ``L`` (H, W, 3), W = 2H, finite
    (negative values from lossy compression are allowed and treated as ringing).

    ``outdoor``: ``None`` decides from the up/down irradiance ratio; ``True``/``False`` asserts
    the scene kind. ``min_direct_to_diffuse``, ``min_glow_contrast``: the thresholds of
    docs/SKIES.md, section 5. Raises ``ValueError`` naming ``name`` and the shape for a bad map."""
    L = check_radiance(L, name=name)
    H, W, _ = L.shape
    g = TexelGrid.of(H, W)
    Y = L @ LUMA
    Yp = np.maximum(Y, 0.0)
    e_up, ratio = _up_down(Yp, g)
    is_out = bool(ratio >= MIN_UP_DOWN_RATIO) if outdoor is None else bool(outdoor)
    base = {"up_down_ratio": ratio, "shape": (H, W)}
    if H < MIN_HEIGHT:
        return _none(
            f"map too coarse to resolve a sun: {H} rows (< {MIN_HEIGHT}, texels of "
            f"{180 / (H - 1):.3g}°)",
            is_out,
            **base,
        )
    if not (e_up > 0 and Y.max() > 0):
        return _none("no light from the upper hemisphere", is_out, **base)

    horizon = -math.sin(0.5 * g.texel)
    search = g.d[..., 1] >= horizon
    S, a0, glow = _glow(Yp, g, search)
    base["glow_contrast"] = glow
    p0 = np.unravel_index(np.argmax(np.where(search, Y, -np.inf)), Y.shape)
    src = _measure(L, Y, g, p0)
    kind, why = "none", "nothing rises above the sky around the brightest texel"
    if src is not None:
        kind, why = _disc_verdict(src, e_up, is_out, ratio, g, min_direct_to_diffuse)
    if kind == "none" and is_out and glow >= min_glow_contrast and S[a0] > 0:
        src, kind, why = _aureole(
            L, Y, g, search, a0, p0, src, why, glow, min_glow_contrast, horizon
        )
    elif kind == "none":
        if not is_out:
            why += f"; indoor scene (up/down irradiance {ratio:.3g} < {MIN_UP_DOWN_RATIO:g})"
        else:
            why += f"; no circumsolar glow ({glow:.3g}× the sky, < {min_glow_contrast:g})"
    why += _below_horizon_note(Y, g, p0, horizon)
    if src is None:
        return _none(why, is_out, **base)
    diag = _diagnostics(src, base, e_up)
    if kind == "none":
        return _none(why, is_out, **diag)
    return _visible(src, kind, why, is_out, diag)


def _disc_verdict(
    src: _Source,
    e_up: float,
    is_out: bool,
    ratio: float,
    g: TexelGrid,
    q_min: float,
) -> tuple[str, str]:
    """``("disc", why)`` when the measured source passes the disc rules, else ``("none", why)``."""
    q, _ = _direct_to_diffuse(src, e_up)
    el = math.degrees(math.asin(float(np.clip(src.direction[1], -1.0, 1.0))))
    clipped = bool(src.clipping)
    bound = " (a lower bound: clipped)" if clipped else ""
    if el < -math.degrees(0.5 * g.texel):
        return "none", f"brightest source is below the horizon (elevation {el:.2f}°): not the sun"
    if src.extended:
        return "none", (
            f"the brightest texel is part of an extended bright region (its half-maximum core "
            f"reaches the {math.degrees(max(math.radians(CORE_SEARCH_DEG), 5 * g.texel)):.3g}° "
            "search cap): sky, cloud, a window or a lit surface, not a disc"
        )
    if not q >= q_min:
        return "none", (
            f"compact source gives direct/diffuse {q:.3g}{bound} < {q_min:g}: too weak for a "
            "sun (sun behind thick cloud, moon, lamp)"
        )
    if not (is_out or (not clipped and q >= CLEAR_SUN_DIRECT_TO_DIFFUSE)):
        return "none", (
            f"compact source with direct/diffuse {q:.3g}{bound}, but the scene looks indoor "
            f"(up/down irradiance {ratio:.3g} < {MIN_UP_DOWN_RATIO:g}): a lamp"
        )
    return "disc", f"compact source, direct/diffuse {q:.3g}{bound}, peak/sky {src.contrast:.3g}"


def _below_horizon_note(Y: np.ndarray, g: TexelGrid, p0, horizon: float) -> str:
    """A note when the map's brightest texel lies below the horizon (and was ignored)."""
    pa = np.unravel_index(np.argmax(Y), Y.shape)
    if g.d[pa][1] >= horizon or not Y[pa] > Y[p0]:
        return ""
    el, az = angles_from_direction(g.d[pa])
    return (
        f" (a brighter source at elevation {el:.1f}°, azimuth {az:.1f}° is below the horizon "
        "and ignored: a lamp or reflection, never the sun)"
    )


def _direct_to_diffuse(src: _Source, e_up: float) -> tuple[float, float]:
    """``(q, E_sky)``: the source's luminance normal irradiance over the horizontal luminance
    irradiance ``E_sky`` of the rest of the upper hemisphere (a lower bound when clipped)."""
    sin_el = max(float(src.direction[1]), 0.0)
    e_src = float(src.excess @ LUMA)
    e_sky = e_up - max(e_src, 0.0) * sin_el
    q = e_src / e_sky if e_sky > 0 else (float("inf") if e_src > 0 else 0.0)
    return q, max(e_sky, 0.0)


# --------------------------------------------------------------------------- files and CLI


def detect_sun_file(path: str | Path, **kwargs) -> SunDetection:
    """:func:`detect_sun` on an HDR file (EXR, its RGB part/layer, or Radiance ``.hdr``) read
    with ``negative="repair"`` (negatives → 0, their count in ``repaired_negatives``).
    ``ValueError`` (naming the file) for unreadable files, no RGB layer and non-2:1 maps."""
    img, report, _ = read_hdr_with_report(path, negative="repair")
    det = detect_sun(img, name=str(path), **kwargs)
    return replace(det, source_file=str(path), repaired_negatives=int(report.n_negative))


def sun_command(path: str, as_json: bool) -> int:
    """``ibl-dr sun HDRI [--json]``: print the detection (a summary, or JSON); returns 0.
    Input errors raise ``ValueError`` naming the file (the CLI turns them into status 2)."""
    det = detect_sun_file(path)
    if as_json:
        print(json.dumps(det.to_json(), indent=2, allow_nan=False))
    else:
        print(f"{path}:\n{det.summary()}")
    return 0
