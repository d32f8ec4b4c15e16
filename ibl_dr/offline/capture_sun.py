"""Find the sun in an HDR equirect capture, measure it, and take it out of the map.

The paper's model lights a point with the sky irradiance ``Pa`` and the sun's ``Pd`` along the
sun vector ``l`` (docs/CONVENTIONS.md). A captured environment map holds both: this module finds
``l`` and the sun's normal irradiance in the map, says whether the capture's sun can be measured
at all (clipped sensors), and gives the map with the sun replaced by the sky around it.

All maps are ``(H, W, 3)`` linear radiance in the equirect layout of :mod:`ibl_dr.core.conventions`
(rows 0 and H − 1 on the poles, ``W = 2H``); texel directions and solid angles come from there.
Luminance is Rec.709 ``Y = 0.2126 R + 0.7152 G + 0.0722 B``. Everything inherits the capture's
unit; only ratios decide.

Method (aperture photometry on the sphere; every region is a spherical cap, so the ``u = 0/1``
seam and the poles need no special case)
----------------------------------------------------------------------------------------------
1. Candidate: the brightest texel (luminance) at or above the horizon (elevation ≥ −½ texel).
   Nothing outdoors is brighter per texel than a visible sun (a reflection of it is dimmer by
   the reflectance), so a visible sun holds the brightest texel. The caps below are centred on
   the middle of the texels within 2 % of it (a saturated top has no single brightest texel).
2. Local sky: per-channel solid-angle-weighted median of the ring ``[r_s, 2 r_s]`` (its part
   above the horizon: the sky behind a low sun, not the ground below it),
   ``r_s = max(4°, 5 texels)``: the sun's disc (0.27°) plus camera blur/bloom fits inside 4°,
   and the median of a ring is the sky gradient's value at its centre and ignores small
   bright things in it.
3. Core: texels within ``r_s`` whose luminance excess over that sky is ≥ ½ the peak's (the
   half-maximum region). ``angular_radius_deg = √(Ω_core/π)`` (for a sun smaller than a texel
   this is the texel's size, an upper bound). A core that reaches the last texel of ``r_s`` is
   an *extended* source (a window, a lit wall, a cloud, the sky), not a disc.
4. Direction: the unit-vector mean of the texel directions within one texel of the core,
   weighted by the positive luminance excess times ΔΩ (partly covered edge texels count with
   their coverage).
5. Irradiance: ``E = Σ (L − b) ΔΩ`` per channel over the cap of radius
   ``R_int = R_core + 2 texels`` (widened over negative texels within 4 texels of it that reach
   −5 % of the peak: lossy-compression ringing, which belongs to the source), ``b`` the
   per-channel median of the ring ``[R_int + 1 texel, max(2 R_int, R_int + 5 texels)]``. This
   is ``Pd`` (normal incidence) in the capture's unit, or ``None`` when the source is clipped.

Decision rules (and why)
------------------------
* **Direct-to-diffuse ratio** ``q = E_Y / E_sky`` (``E_sky``: the horizontal irradiance of the
  rest of the upper hemisphere, i.e. the paper's ``Pd/Pa``, meteorology's DNI/DHI). A sun must
  give ``q ≥ 0.05``: below that a surface facing it gains < 5 % over the sky light, its shadows
  have < 5 % contrast and ``Pd`` is lost in ``Pa``. Clear skies give 3–10 (the two Hosek–Wilkie
  captures: 5.6, 5.7), thin cloud 0.1–1, an overcast sky with the sun's position just
  discernible ~0.001–0.01 (city.exr: 0.002); a moon or a lamp in a daylight sky is orders of
  magnitude below. For a clipped source ``q`` is a lower bound; a clipped compact core that
  fails it is still taken as an over-exposed sun when it sits in a circumsolar glow (see
  "Aureole").
* **Above the horizon**: the centroid's elevation ≥ −½ texel. A source below it is a lamp, a
  reflection or a glint, never the sun.
* **Outdoors**: up/down irradiance ratio ``E(+Y)/E(−Y) ≥ 1.5`` (sun included). Energy
  conservation on an open ground of albedo ρ gives ``E(−Y) = ρ E(+Y)``, so the ratio is ``1/ρ``
  ≥ 1.5 for every ground but fresh snow/ice (ρ > 0.67); indoors walls, floor and ceiling
  exchange light and the ratio is near 1 (apartment.exr: 1.17; the outdoor captures 3.2–18).
  Needed for every sun except an unclipped one with ``q ≥ 1`` (more direct light than all the
  diffuse light together is what a clear sun gives; this keeps sunny snow scenes).
  ``outdoor=`` overrides the test.
* **Compact**: the half-maximum core lies inside ``r_s`` (see 3).
* **Aureole** (sun behind thin cloud or haze, no measurable disc): when no disc passes in an
  outdoor scene, the map is smoothed with a 2° Gaussian; its brightest point above the horizon
  must be ≥ 2.5× the sky's 75th-percentile radiance (solid-angle weighted, upper hemisphere).
  That is twice the structure of a CIE standard overcast sky (its zenith maximum is 1.2× its
  75th percentile, with no azimuthal peak); the overcast city.exr gives 1.8, the dusk glow of
  venice.exr 4.2 (the clear Hosek–Wilkie skies with their discs removed: 1.9 and 4.1, so only
  strong glows count). The direction is then that of the brightest texel within 10° of the
  glow's peak (the thinnest cloud in front of the sun), measured as in 2–5, with
  ``kind = "aureole"``; the irradiance is what that core adds over the glow around it (small).
  A hidden sun's direction is uncertain by about ``angular_radius_deg`` or more. If that core
  is compact and clipped, it is an over-exposed sun whose energy is unmeasurable:
  ``kind = "disc"``, ``clipped = True``. The glow is computed from the upper hemisphere only
  (a lamp on the ground makes no glow in the sky).

Clipping (``clipped = True``, ``irradiance = None``): any of
* a **plateau**: in some channel the core texels within 2 % of the core's maximum cover
  ≥ 2.5 resolution elements (a texel's height squared, (π/(H − 1))², so that the thin texels
  near the poles count by their solid angle) and ≥ 25 % of the core's solid angle. Flatness can
  only show on a source wider than the resolution: an unclipped sun smaller than a texel covers
  its few texels by different fractions and ≤ ~2 resolution elements in all, and a resolved
  sun is limb-darkened (I(μ) ≈ 1 − 0.6 (1 − μ) in the visible: only ≈ 7 % of its disc lies
  within 2 % of the centre). A clipped sun shows a plateau once its saturated blob (disc plus
  the glare of an over-exposed lens) exceeds 2.5 resolution elements; one that saturates fewer
  texels is caught only by its colour. A perfectly flat resolved disc is reported clipped;
* **channel inconsistency**: per channel the ratio ``k = (core excess)/(sky around it)``. The
  beam is the same sunlight as the sky's, but transmitted (exp(−m τ(λ)), τ falling with λ)
  rather than scattered (efficiency rising toward blue), so ``k`` does not rise from R to G to
  B; the test flags ``k_G > 2 k_R`` or ``k_B > 2 k_G`` (a blue or magenta core: saturated or
  badly reconstructed channels, like park.exr's pure-blue sun). Ratios of the same texels'
  channels cancel the white balance;
* a peak at the half-float maximum 65504.

Known limits: a moonlit night sky is photometrically a scaled sunny day (moonlight is sunlight)
and is reported as a sun; only an absolute calibration separates them. A sun clipped so low that
its measurable excess is < 5 % of the sky comes out as an aureole or not at all. A sunny snow
scene with a clipped sun looks indoor (pass ``outdoor=True``). Bright sunlit clouds with the
sun hidden elsewhere can pass the aureole test.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
from scipy.ndimage import gaussian_filter1d

from ibl_dr.core.conventions import pixel_directions, pixel_solid_angles
from ibl_dr.core.envmap import check_radiance
from ibl_dr.core.exr import HALF_MAX, read_exr_with_report
from ibl_dr.core.io import json_safe
from ibl_dr.scene.sun import angles_from_direction

__all__ = [
    "LUMA",
    "SunDetection",
    "detect_sun",
    "detect_sun_file",
    "remove_sun",
    "sun_command",
]

#: Rec.709 luminance weights.
LUMA = np.array([0.2126, 0.7152, 0.0722])

#: Decision thresholds (module docstring gives the reasoning).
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


@dataclass(frozen=True)
class _Grid:
    """Texel geometry of an (H, W) map: ``d`` (H, W, 3), ``dO`` (H, W) sr, ``texel`` rad."""

    H: int
    W: int
    d: np.ndarray
    dO: np.ndarray
    texel: float

    @classmethod
    def of(cls, H: int, W: int) -> _Grid:
        return cls(H, W, pixel_directions(H, W), pixel_solid_angles(H, W), math.pi / (H - 1))

    def angle(self, c: np.ndarray) -> np.ndarray:
        """Angle (rad) of every texel from unit direction ``c``, (H, W)."""
        return np.arccos(np.clip(self.d @ c, -1.0, 1.0))


def _wquantile(v: np.ndarray, w: np.ndarray, q: float) -> float:
    """Weighted ``q``-quantile of values ``v`` (N,) with weights ``w`` (N,) ≥ 0."""
    if v.size == 0:
        return float("nan")
    order = np.argsort(v, kind="stable")
    cw = np.cumsum(w[order])
    k = int(np.searchsorted(cw, q * cw[-1]))
    return float(v[order][min(k, v.size - 1)])


def _ring_median(
    L: np.ndarray, g: _Grid, ang: np.ndarray, r0: float, r1: float, sky_only: bool
) -> np.ndarray:
    """Per-channel ΔΩ-weighted median of ``L`` (H, W, 3) over ``r0 ≤ ang < r1`` → (3,).

    ``sky_only``: use the ring's texels above the horizon when there are ≥ 8 of them (the sky
    behind a low sun, not the ground under it)."""
    m = (ang >= r0) & (ang < r1)
    if sky_only and np.count_nonzero(m & (g.d[..., 1] > 0)) >= 8:
        m &= g.d[..., 1] > 0
    if not m.any():
        return np.zeros(3)
    w = g.dO[m]
    return np.array([_wquantile(L[m, c], w, 0.5) for c in range(3)])


def _unit(v: np.ndarray) -> np.ndarray | None:
    n = float(np.linalg.norm(v))
    return v / n if n > 0 and np.isfinite(n) else None


def _smooth_sphere(Y: np.ndarray, g: _Grid, sigma_deg: float) -> np.ndarray:
    """Approximate Gaussian blur of an (H, W) map on the sphere (σ in degrees): per row along
    the longitude with σ/sin θ (wrapping the seam), then along the latitude."""
    sigma = math.radians(sigma_deg)
    theta = np.arange(g.H) * g.texel
    col = 2.0 * math.pi / g.W
    out = np.empty_like(Y)
    for i in range(g.H):
        s = math.sin(theta[i])
        sc = sigma / (col * s) if s > 1e-9 else np.inf
        if sc > g.W:
            out[i] = Y[i].mean()
        else:
            out[i] = gaussian_filter1d(Y[i], sc, mode="wrap")
    return gaussian_filter1d(out, sigma / g.texel, axis=0, mode="nearest")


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


def _measure(L: np.ndarray, Y: np.ndarray, g: _Grid, p0: tuple[int, int]) -> _Source | None:
    """Aperture photometry of the source whose brightest texel is ``p0`` (steps 2–5 of the
    module docstring), or ``None`` when it does not rise above its ring."""
    r_s = max(math.radians(CORE_SEARCH_DEG), 5 * g.texel)
    # Centre: the brightest texel, or the middle of the texels within 2 % of it (a flat,
    # saturated top has no single brightest texel).
    top = (g.angle(g.d[p0]) <= r_s) & (Y >= (1.0 - PLATEAU_NEAR) * Y[p0])
    c0 = _unit((g.dO[top][:, None] * g.d[top]).sum(axis=0))
    ang0 = g.angle(g.d[p0] if c0 is None else c0)
    above = bool(g.d[p0][1] > 0)
    b0 = _ring_median(L, g, ang0, r_s, 2 * r_s, above)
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
    c = _unit((w[:, None] * g.d[support]).sum(axis=0))
    if c is None:
        return None
    ang = g.angle(c)
    r_int = r_core + 2 * g.texel
    ringing = (L < -RINGING_FRACTION * float(L[p0].max())).any(axis=2)
    neg = ringing & (ang <= r_int + 4 * g.texel)
    if neg.any():
        r_int = max(r_int, float(ang[neg].max()) + 0.5 * g.texel)
    region = ang <= r_int
    b = _ring_median(L, g, ang, r_int + g.texel, max(2 * r_int, r_int + 5 * g.texel), above)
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
    L: np.ndarray, core: np.ndarray, ratios: np.ndarray | None, g: _Grid
) -> tuple[str, ...]:
    """Which saturation tests fire on the core (module docstring, "Clipping")."""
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
    if abs(peak - HALF_MAX) <= 1e-3 * HALF_MAX:  # only a half file holds exactly this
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
    the scene kind. ``min_direct_to_diffuse``, ``min_glow_contrast``: the thresholds of the
    module docstring. Raises ``ValueError`` naming ``name`` and the shape for a bad map."""
    L = check_radiance(L, name=name)
    H, W, _ = L.shape
    g = _Grid.of(H, W)
    Y = L @ LUMA
    Yp = np.maximum(Y, 0.0)
    cos_up = g.d[..., 1]
    w_up = g.dO * np.maximum(cos_up, 0.0)
    e_up = float((Yp * w_up).sum())
    e_dn = float((Yp * g.dO * np.maximum(-cos_up, 0.0)).sum())
    ratio = e_up / e_dn if e_dn > 0 else (float("inf") if e_up > 0 else float("nan"))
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
    search = cos_up >= horizon
    upper = cos_up > 0
    sky_p75 = _wquantile(Yp[upper], g.dO[upper], 0.75)
    S = _smooth_sphere(np.where(search, Yp, 0.0), g, GLOW_SIGMA_DEG)  # no glow from the ground
    a0 = np.unravel_index(np.argmax(np.where(search, S, -np.inf)), S.shape)
    glow = float(S[a0]) / sky_p75 if sky_p75 > 0 else float("inf")
    base["glow_contrast"] = glow

    p0 = np.unravel_index(np.argmax(np.where(search, Y, -np.inf)), Y.shape)
    src = _measure(L, Y, g, p0)
    kind, why = "none", "nothing rises above the sky around the brightest texel"
    if src is not None:
        kind, why = _disc_verdict(src, e_up, is_out, ratio, g, min_direct_to_diffuse)

    if kind == "none" and is_out and glow >= min_glow_contrast and S[a0] > 0:
        near = search & (g.angle(g.d[a0]) <= math.radians(GLOW_SEARCH_DEG))
        p1 = np.unravel_index(np.argmax(np.where(near, Y, -np.inf)), Y.shape)
        src1 = src if p1 == p0 else _measure(L, Y, g, p1)
        if src1 is not None and src1.direction[1] >= horizon:
            src = src1
            if src.clipping and not src.extended:
                kind = "disc"
                why = (
                    f"a saturated compact core in a circumsolar glow {glow:.3g}× the sky's 75th "
                    f"percentile: an over-exposed sun ({why})"
                )
            else:
                kind = "aureole"
                why = (
                    f"no compact disc ({why}), but a circumsolar glow {glow:.3g}× the sky's 75th "
                    f"percentile (≥ {min_glow_contrast:g}): sun behind thin cloud or haze, "
                    "direction from the glow's brightest core"
                )
    elif kind == "none":
        if not is_out:
            why += f"; indoor scene (up/down irradiance {ratio:.3g} < {MIN_UP_DOWN_RATIO:g})"
        else:
            why += f"; no circumsolar glow ({glow:.3g}× the sky, < {min_glow_contrast:g})"
    why += _below_horizon_note(Y, g, p0, horizon)

    if src is None:
        return _none(why, is_out, **base)
    q, e_sky = _direct_to_diffuse(src, e_up)
    diag = dict(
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
    if kind == "none":
        return _none(why, is_out, **diag)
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


def _disc_verdict(
    src: _Source,
    e_up: float,
    is_out: bool,
    ratio: float,
    g: _Grid,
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


def _below_horizon_note(Y: np.ndarray, g: _Grid, p0, horizon: float) -> str:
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


# --------------------------------------------------------------------------- removal


def remove_sun(L: np.ndarray, detection: SunDetection, *, name: str = "L") -> np.ndarray:
    """The sky without the sun, ``(H, W, 3)`` float32: ``L`` with the detection's region (the
    cap of radius ``region_radius_deg`` around ``direction``) replaced by a smooth surface
    fitted to the ring ``[R + 1 texel, 2R + 2 texels]`` around it — per channel, weighted least
    squares (weights ΔΩ) of a quadratic in the cap's tangent-plane coordinates (a plane, or the
    ring's median, when the ring has few texels), with 3-MAD outliers dropped twice — clamped to
    the ring's range, so never negative or NaN. Texels outside the region are returned unchanged;
    without a visible sun the result is a copy of ``L``.

    Raises ``ValueError`` when ``L``'s shape differs from the detected map's."""
    L = check_radiance(L, name=name)
    H, W, _ = L.shape
    if detection.shape is not None and tuple(detection.shape) != (H, W):
        raise ValueError(
            f"{name}: shape {(H, W)} differs from the detection's map {tuple(detection.shape)}"
        )
    out = L.astype(np.float32)
    if not detection.sun_visible or detection.direction is None:
        return out
    g = _Grid.of(H, W)
    c = np.asarray(detection.direction, dtype=np.float64)
    ang = g.angle(c)
    R = math.radians(detection.region_radius_deg)
    region = ang <= R
    ring = (ang >= R + g.texel) & (ang < 2 * R + 2 * g.texel)
    if ring.sum() < 6:
        ring = ~region
    t1 = _unit(np.cross(c, [0.0, 1.0, 0.0]) if abs(c[1]) < 0.9 else np.cross(c, [1.0, 0.0, 0.0]))
    t2 = np.cross(c, t1)
    X = _design(g.d[ring] @ t1, g.d[ring] @ t2, int(ring.sum()))
    Xr = _design(g.d[region] @ t1, g.d[region] @ t2, int(ring.sum()))
    w = np.sqrt(g.dO[ring])
    for ch in range(3):
        y = np.maximum(L[ring, ch], 0.0)
        out[region, ch] = _robust_fill(X, y, w, Xr).astype(np.float32)
    return out


def _design(x: np.ndarray, y: np.ndarray, n_fit: int) -> np.ndarray:
    """Polynomial features of tangent-plane coordinates: quadratic with ≥ 30 fitting texels,
    a plane with ≥ 6, else a constant."""
    cols = [np.ones_like(x)]
    if n_fit >= 6:
        cols += [x, y]
    if n_fit >= 30:
        cols += [x * x, x * y, y * y]
    return np.stack(cols, axis=1)


def _robust_fill(X: np.ndarray, y: np.ndarray, w: np.ndarray, Xr: np.ndarray) -> np.ndarray:
    """Weighted least-squares fit of ``y ≈ X β`` dropping 3-MAD outliers (twice), evaluated at
    ``Xr`` and clamped to ``[min y, max y]``; zeros when there is nothing to fit."""
    if y.size == 0:
        return np.zeros(Xr.shape[0])
    keep = np.ones(y.size, dtype=bool)
    beta = np.zeros(X.shape[1])
    beta[0] = float(np.median(y))
    for _ in range(3):
        if keep.sum() < X.shape[1]:
            break
        beta, *_ = np.linalg.lstsq(X[keep] * w[keep, None], y[keep] * w[keep], rcond=None)
        res = np.abs(y - X @ beta)
        keep = res <= 3.0 * 1.4826 * float(np.median(res[keep])) + 1e-12 * float(y.max())
    fill = Xr @ beta
    fill = np.where(np.isfinite(fill), fill, float(np.median(y)))
    return np.clip(fill, float(y.min()), float(y.max()))


# --------------------------------------------------------------------------- files and CLI


def detect_sun_file(path: str | Path, **kwargs) -> SunDetection:
    """:func:`detect_sun` on an EXR file read with ``negative="repair"`` (negatives → 0, their
    count in ``repaired_negatives``); RGBA files use RGB. ``ValueError`` (naming the file) for
    unreadable files, other channel sets and non-2:1 maps."""
    img, report = read_exr_with_report(path, negative="repair")
    if img.ndim != 3 or img.shape[2] not in (3, 4):
        raise ValueError(f"{path}: expected an RGB(A) environment map, got shape {img.shape}")
    det = detect_sun(img[..., :3], name=str(path), **kwargs)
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
