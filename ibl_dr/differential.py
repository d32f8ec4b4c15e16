"""Path-traced reference composites by differential rendering (Debevec 1998).

P. Debevec, "Rendering synthetic objects into real scenes", SIGGRAPH 1998: path-trace the local
scene with the virtual objects (``L_obj``) and without (``L_noobj``) under the frame's true
lighting, and composite onto the background frame ``B``::

    R = M·L_obj + (1 − M)·(B + L_obj − L_noobj)

``M`` the object mask. On real surfaces the difference carries everything the objects do to
the scene — their shadows, the light they reflect onto it — so ``R`` is the ground truth of an
augmented frame (:mod:`ibl_dr.augment`).

Both renders use the same sampler seed: a pixel none of whose paths meets an object gets the
same samples twice, so ``L_obj − L_noobj`` is exactly 0 there (tested) and the difference is
noisy only where the objects act. They are path-traced only inside the objects' *influence
box*: the object pixels and the real pixels whose sun ray an object blocks (Mitsuba shadow rays,
:func:`ibl_dr.render.mitsuba_check.reference_layer`), grown by ``margin`` pixels for the light
the objects reflect nearby; outside it ``R = B`` (what the object reflects farther away is
below the frames' noise). A crop a tenth of the frame affords ~10× the samples.

Samples by convergence (:func:`render_pair`): passes of ``spp`` samples until the median over
the object pixels of the per-pixel relative standard error — from the spread of the passes'
luminance — is below ``rel_se``, or ``max_passes``. Noise left in the reference raises any
per-pixel error measured against it; the evaluation reports that floor.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ibl_dr import mitsuba_scene as MS
from ibl_dr import reference as R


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
    ``spp`` samples per pixel used; ``rel_se`` the per-pixel relative standard error reached
    (median over the object pixels); ``halves``: ``L_obj`` of the even and of the odd passes
    (independent estimates, for the reference's own noise floor), or None."""

    L_obj: np.ndarray
    L_noobj: np.ndarray
    box: Box
    mask: np.ndarray
    influence: np.ndarray
    spp: int
    rel_se: float
    halves: tuple | None = None


def influence_box(mask: np.ndarray, shadow: np.ndarray, *, margin: int = 16) -> Box:
    """The bounding box of ``mask | shadow`` ``(H, W)`` grown by ``margin`` px (clipped)."""
    H, W = mask.shape
    ys, xs = np.nonzero(mask | shadow)
    if len(ys) == 0:
        return Box(0, 0, 0, 0)
    y0, y1 = max(int(ys.min()) - margin, 0), min(int(ys.max()) + margin + 1, H)
    x0, x1 = max(int(xs.min()) - margin, 0), min(int(xs.max()) + margin + 1, W)
    return Box(x0, y0, x1 - x0, y1 - y0)


def _camera_scene(scene, state, box: Box, *, spp: int, include_virtual: bool, max_depth: int):
    sensor = MS.perspective_sensor_dict(scene.camera, spp=spp)
    sensor["film"].update(
        crop_offset_x=box.x0, crop_offset_y=box.y0, crop_width=box.w, crop_height=box.h
    )
    return MS.build(
        scene,
        emitter=state.emitter(),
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
    spp: int = 256,
    rel_se: float = 0.01,
    max_passes: int = 8,
    max_depth: int = 8,
    margin: int = 16,
    seed: int = 0,
) -> ReferencePair:
    """Path-trace ``L_obj`` and ``L_noobj`` in the influence box of ``mask`` (object pixels) and
    ``shadow`` (real pixels an object shades) under ``state`` (:class:`ibl_dr.frames.SkyState`)
    until converged (module docstring)."""
    box = influence_box(mask, shadow, margin=margin)
    if box.w == 0:
        z = np.zeros((0, 0, 3))
        return ReferencePair(z, z, box, mask, shadow, 0, 0.0)
    obj = _camera_scene(scene, state, box, spp=spp, include_virtual=True, max_depth=max_depth)
    bg = _camera_scene(scene, state, box, spp=spp, include_virtual=False, max_depth=max_depth)
    m = mask[box.slices()]
    if not m.any():
        m = shadow[box.slices()]
    sum_obj, sum_bg, sq = 0.0, 0.0, 0.0
    half = [0.0, 0.0]
    k, se = 0, np.inf
    while k < max_passes:
        a = R.render(obj, spp=spp, seed=seed * 1009 + k).astype(np.float64)
        b = R.render(bg, spp=spp, seed=seed * 1009 + k).astype(np.float64)
        sum_obj, sum_bg = sum_obj + a, sum_bg + b
        half[k % 2] = half[k % 2] + a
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
    halves = None
    if k >= 2:
        halves = (half[0] / ((k + 1) // 2), half[1] / (k // 2))
    return ReferencePair(sum_obj / k, sum_bg / k, box, mask, shadow, spp * k, se, halves)


def composite(pair: ReferencePair, background: np.ndarray) -> np.ndarray:
    """The reference ``R = M·L_obj + (1 − M)·(B + L_obj − L_noobj)`` ``(H, W, 3)``; ``R = B``
    outside the influence box."""
    R_ = np.array(background, dtype=np.float64, copy=True)
    if pair.box.w == 0:
        return R_
    sl = pair.box.slices()
    M = pair.mask[sl][..., None]
    R_[sl] = np.where(M, pair.L_obj, R_[sl] + pair.L_obj - pair.L_noobj)
    return R_
