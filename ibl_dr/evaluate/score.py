"""One augmented frame scored against its path-traced reference: the one scoring of
``ibl-dr evaluate``, ``ibl-dr study`` and the replay's evaluated frames.

Both images go to the display at one exposure, the reference's log-average
(:func:`ibl_dr.core.display.auto_exposure`), and are compared by ΔE2000 (CIEDE2000, Luo, Cui &
Rigg 2001) per region (:func:`ibl_dr.evaluate.metrics.regions_of`: ``object``, ``shadow``,
``edges``, ``rest``), with the relative luminance error and RMSE of the linear radiance; beside
it the ΔE2000 against the reference's additive form (Debevec 1998) and the reference's own noise
floor (:func:`ibl_dr.evaluate.references.reference_noise`). Images ``(H, W, 3)`` linear radiance
in the frame's unit; ΔE2000 unitless.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ibl_dr.core.display import auto_exposure, to_display
from ibl_dr.core.io import write_png
from ibl_dr.evaluate.metrics import delta_e2000, heat_map, region_mean, region_metrics
from ibl_dr.evaluate.references import Reference, reference_noise

#: The regions whose additive-reference ΔE2000 and noise floor are reported.
FOCUS = ("object", "shadow")

#: The ΔE2000 at the top of the heat map (``delta_e.png``).
HEAT_MAX = 5.0


@dataclass(frozen=True)
class FrameScore:
    """A frame's score: the display ``exposure`` and images ``test8``, ``ref8`` (uint8 sRGB),
    ``delta_e`` ``(H, W)``, the ``regions`` (boolean masks by name), ``metrics`` per region
    (:func:`~ibl_dr.evaluate.metrics.region_metrics`), ``additive`` (mean ΔE2000 against the
    additive form over :data:`FOCUS`) and ``noise_floor`` (the reference's, over :data:`FOCUS`);
    ``None`` where not asked for."""

    exposure: float
    test8: np.ndarray
    ref8: np.ndarray
    delta_e: np.ndarray
    regions: dict
    metrics: dict
    additive: dict | None = None
    noise_floor: dict | None = None


def score_frame(test: np.ndarray, ref: Reference, regions: dict, *, exposure: float | None = None,
                additive: bool = True, noise: bool = True) -> FrameScore:  # fmt: skip
    """Score the augmented frame ``test`` against ``ref`` over ``regions`` (module docstring);
    ``exposure``: the display exposure (default the reference's); ``additive``, ``noise``:
    whether to compute those figures (each costs a ΔE2000 image)."""

    k = auto_exposure(ref.R) if exposure is None else exposure
    test8, ref8 = to_display(test, exposure=k), to_display(ref.R, exposure=k)
    dE = delta_e2000(test8, ref8)
    metrics = {name: region_metrics(test, ref.R, dE, m) for name, m in regions.items()}
    add = None
    if additive:
        dE_add = delta_e2000(test8, to_display(ref.R_additive, exposure=k))
        add = {name: region_mean(dE_add, regions[name]) for name in FOCUS}
    floor = reference_noise(ref.R_half, regions, k) if noise else None
    return FrameScore(k, test8, ref8, dE, regions, metrics, add, floor)


def write_score_images(folder: Path, score: FrameScore) -> None:
    """``augmented.png``, ``reference.png`` and ``delta_e.png`` (ΔE2000 heat map, 0 to
    :data:`HEAT_MAX`) of ``score`` into ``folder`` (made if missing)."""
    folder.mkdir(parents=True, exist_ok=True)
    write_png(folder / "augmented.png", score.test8)
    write_png(folder / "reference.png", score.ref8)
    write_png(folder / "delta_e.png", heat_map(score.delta_e, HEAT_MAX))
