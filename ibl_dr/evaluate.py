"""Evaluation against ground truth (the only module, with capture synthesis, that reads the
scenes' ``albedo_truth``)."""

from __future__ import annotations

import numpy as np

from ibl_dr import mitsuba_scene as MS
from ibl_dr import reference as R
from ibl_dr.scene import Scene


def truth_albedo_envmap(
    scene: Scene, height: int, width: int, *, spp: int = 1024, passes: int = 4
) -> np.ndarray:
    """Ground-truth albedo env map ``(H, W, 3)``: the true albedo averaged over each texel's
    footprint (Mitsuba ``aov`` albedo through the equirect sensor, box filter, ``spp × passes``
    samples — the textures vary within a footprint, so fewer leave ~1 % noise); 0 on sky."""
    ms = MS.build(
        scene,
        sensors={
            "capture": R.equirect_sensor_dict(scene.capture.position_m, height, width, spp=spp)
        },
        integrator={"type": "aov", "aovs": "albedo:albedo"},
    )
    return R.render(ms, spp=spp, passes=passes, seed=11).astype(np.float64)


def mean_abs_rel_error(estimate: np.ndarray, truth: np.ndarray, mask: np.ndarray) -> float:
    """Mean over ``mask`` texels and channels of ``|est − truth| / truth``."""
    e, t = estimate[mask], truth[mask]
    return float(np.mean(np.abs(e - t) / np.maximum(t, 1e-3)))
