"""Path-traced reference composites by differential rendering (Debevec 1998).

P. Debevec, "Rendering synthetic objects into real scenes", SIGGRAPH 1998: path-trace the local
scene with the virtual objects (``L_obj``) and without (``L_noobj``) under the frame's true
lighting, and composite onto the background frame ``B``::

    R = M·L_obj + (1 − M)·(B + L_obj − L_noobj)              (additive, Debevec's)
    R = M·L_obj + (1 − M)·B·L_obj / L_noobj                 (ratio)

``M`` the object mask. On real surfaces the difference carries everything the objects do to
the scene (their shadows, the light they reflect onto it), so ``R`` is the ground truth of an
augmented frame (:mod:`ibl_dr.augment.augmenter`). The forms agree in expectation; the ratio form
scales the frame's own noise with the shading, as the real-time compositor does, and is the one
measured against (:mod:`ibl_dr.cli.evaluate`).

Each pass renders the sun alone and the sky alone (``sun_scale``/``sky_scale`` 0) and adds them,
with a stratified sampler (:data:`SAMPLER`); both renders of a pair use the same seed, so
``L_obj − L_noobj`` is exactly 0 where no path meets an object. They are path-traced only inside
the objects' influence box (the object pixels and the real pixels whose sun ray an object blocks,
grown by ``margin`` pixels); outside it ``R = B``. Passes are added until the median relative
standard error over the object pixels is below ``rel_se``, or ``max_passes``
(:func:`render_pair`). Images ``(H, W, 3)``: linear radiance in the frame's unit. The reasons and
the measurements: docs/EVALUATE.md.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ibl_dr.mitsuba import build as MS
from ibl_dr.mitsuba import wrappers as R


@dataclass(frozen=True)
class Box:
    """Pixel box ``[x0, x0 + w) × [y0, y0 + h)`` of the camera image (row 0 at the top)."""

    x0: int
    y0: int
    w: int
    h: int

    def slices(self) -> tuple[slice, slice]:
        return slice(self.y0, self.y0 + self.h), slice(self.x0, self.x0 + self.w)


@dataclass
class ReferencePair:
    """``L_obj``, ``L_noobj`` ``(h, w, 3)`` inside ``box``; ``mask`` ``(H, W)`` object pixels;
    ``influence`` ``(H, W)`` the pixels the objects shade (sun blocked, real surfaces);
    ``spp`` samples per pixel used (sun and sky together); ``rel_se`` the per-pixel relative
    standard error reached (median over the object pixels); ``halves``, ``halves_noobj``:
    ``L_obj``, ``L_noobj`` of the even and of the odd passes (independent estimates, for the
    reference's own noise floor), or None."""

    L_obj: np.ndarray
    L_noobj: np.ndarray
    box: Box
    mask: np.ndarray
    influence: np.ndarray
    spp: int
    rel_se: float
    halves: tuple | None = None
    halves_noobj: tuple | None = None

    def half(self, k: int) -> ReferencePair:
        """The pair made of the even (``k`` 0) or odd (1) passes alone."""
        if self.halves is None:
            raise ValueError("ReferencePair.half: fewer than two passes")
        return ReferencePair(self.halves[k], self.halves_noobj[k], self.box, self.mask,
                             self.influence, self.spp // 2, self.rel_se)  # fmt: skip


def influence_box(mask: np.ndarray, shadow: np.ndarray, *, margin: int = 16) -> Box:
    """The bounding box of ``mask | shadow`` ``(H, W)`` grown by ``margin`` px (clipped)."""
    H, W = mask.shape
    ys, xs = np.nonzero(mask | shadow)
    if len(ys) == 0:
        return Box(0, 0, 0, 0)
    y0, y1 = max(int(ys.min()) - margin, 0), min(int(ys.max()) + margin + 1, H)
    x0, x1 = max(int(xs.min()) - margin, 0), min(int(xs.max()) + margin + 1, W)
    return Box(x0, y0, x1 - x0, y1 - y0)


def _camera_scene(scene, emitter: dict, box: Box, *, spp: int, include_virtual: bool,
                  max_depth: int):  # fmt: skip
    sensor = MS.perspective_sensor_dict(scene.camera, spp=spp, sampler=SAMPLER)
    sensor["film"].update(
        crop_offset_x=box.x0, crop_offset_y=box.y0, crop_width=box.w, crop_height=box.h
    )
    return MS.build(
        scene,
        emitter=emitter,
        sensors={"camera": sensor},
        include_virtual=include_virtual,
        integrator={"type": "path", "max_depth": max_depth},
    )


def render_pair(
    scene,
    state,
    mask: np.ndarray,
    shadow: np.ndarray,
    *,
    spp: int = 512,
    rel_se: float = 0.005,
    max_passes: int = 8,
    max_depth: int = 8,
    margin: int = 16,
    seed: int = 0,
) -> ReferencePair:
    """Path-trace ``L_obj`` and ``L_noobj`` in the influence box of ``mask`` (object pixels) and
    ``shadow`` (real pixels an object shades) under ``state``
    (:class:`ibl_dr.evaluate.frames.SkyState`) until converged (module docstring): passes of ``spp``
    samples per pixel shared by the sun and the sky (:func:`_lights`; ``ReferencePair.spp`` counts
    those used)."""
    box = influence_box(mask, shadow, margin=margin)
    if box.w == 0:
        z = np.zeros((0, 0, 3))
        return ReferencePair(z, z, box, mask, shadow, 0, 0.0)
    lights = _lights(state, spp)
    obj = [(_camera_scene(scene, e, box, spp=n, include_virtual=True, max_depth=max_depth), n)
           for e, n in lights]  # fmt: skip
    bg = [(_camera_scene(scene, e, box, spp=n, include_virtual=False, max_depth=max_depth), n)
          for e, n in lights]  # fmt: skip
    per_pass = sum(n for _, n in lights)
    m = mask[box.slices()]
    if not m.any():
        m = shadow[box.slices()]
    sum_obj, sum_bg, sq = 0.0, 0.0, 0.0
    half, half_bg = [0.0, 0.0], [0.0, 0.0]
    k, se = 0, np.inf
    while k < max_passes:
        # the same seed with and without the objects (module docstring), another per light
        a = sum(R.render(s, spp=n, seed=(seed * 1009 + k) * 2 + j).astype(np.float64)
                for j, (s, n) in enumerate(obj))  # fmt: skip
        b = sum(R.render(s, spp=n, seed=(seed * 1009 + k) * 2 + j).astype(np.float64)
                for j, (s, n) in enumerate(bg))  # fmt: skip
        sum_obj, sum_bg = sum_obj + a, sum_bg + b
        half[k % 2] = half[k % 2] + a
        half_bg[k % 2] = half_bg[k % 2] + b
        Y = a[m].mean(axis=-1) if m.any() else a.mean(axis=-1).ravel()
        sq = sq + Y * Y
        k += 1
        if k >= 2:
            mu = (sum_obj[m] if m.any() else sum_obj.reshape(-1, 3)).mean(axis=-1) / k
            var = np.maximum(sq / k - mu * mu, 0.0) * k / (k - 1)
            rel = np.sqrt(var / k) / np.maximum(mu, 1e-12)
            se = float(np.median(rel))
            if se <= rel_se:
                break
    halves = halves_bg = None
    if k >= 2:
        n0, n1 = (k + 1) // 2, k // 2
        halves, halves_bg = (half[0] / n0, half[1] / n1), (half_bg[0] / n0, half_bg[1] / n1)
    return ReferencePair(sum_obj / k, sum_bg / k, box, mask, shadow, per_pass * k, se, halves,
                         halves_bg)  # fmt: skip


def _lights(state, spp: int) -> list[tuple[dict, int]]:
    """``[(emitter, spp)]``: the sun alone and the sky alone (module docstring), ``spp`` shared
    between them, each share rounded down to a power of 4 (square strata for :data:`SAMPLER`;
    at least 1); one of them alone when the other's scale is 0."""
    parts = [(sun, sky) for sun, sky in ((True, False), (False, True))
             if (state.sun_scale if sun else state.sky_scale) > 0]  # fmt: skip
    if not parts:
        raise ValueError("render_pair: the state has neither sun nor sky (both scales 0)")
    share = max(spp // len(parts), 1)
    n = 1 << (2 * ((share.bit_length() - 1) // 2))  # the largest power of 4 ≤ share
    return [(state.emitter(sun=sun, sky=sky), n) for sun, sky in parts]


FORMS = ("ratio", "additive")
#: The references' Mitsuba sampler: correlated multi-jittered samples. Measured on the
#: courtyard's object at 10:00, per light, equal spp and time: relative standard error 0.043 →
#: 0.032 (sky), 0.124 → 0.113 (sun) against ``independent``; the mean over a frame equals
#: ``independent``'s to 0.05 % (``ldsampler``, a (0, 2)-sequence, was as good on noise but
#: 1.4 % high with ``sunsky``'s sun-or-sky choice at path depth 8). Its strata take a square
#: number of samples; the passes use powers of 4.
SAMPLER = "multijitter"


def composite(pair: ReferencePair, background: np.ndarray, *, form: str = "ratio") -> np.ndarray:
    """The reference ``R`` ``(H, W, 3)`` over the frame ``B`` (module docstring): ``M·L_obj``
    on the objects; on real pixels ``B·L_obj/L_noobj`` (``form="ratio"``) or
    ``B + L_obj − L_noobj`` (``"additive"``, Debevec 1998). The ratio form takes the additive
    one in a channel where ``L_noobj`` is 0 (no light to scale there without the objects).
    ``R = B`` outside the influence box."""
    if form not in FORMS:
        raise ValueError(f"composite: form must be one of {FORMS}, got {form!r}")
    R_ = np.array(background, dtype=np.float64, copy=True)
    if pair.box.w == 0:
        return R_
    sl = pair.box.slices()
    M = pair.mask[sl][..., None]
    B, L1, L0 = R_[sl], pair.L_obj, pair.L_noobj
    real = B + L1 - L0
    if form == "ratio":
        lit = L0 > 0
        real = np.where(lit, B * np.divide(L1, L0, out=np.ones_like(L1), where=lit), real)
    R_[sl] = np.where(M, L1, real)
    return R_
