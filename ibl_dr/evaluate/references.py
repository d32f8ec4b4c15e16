"""Path-traced reference composites for scoring: the frame's spp, the reference noise floor, the
reference task and its on-disk cache."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ibl_dr.core.display import to_display
from ibl_dr.core.io import write_bytes_atomic
from ibl_dr.evaluate import differential as DF
from ibl_dr.evaluate.frames import true_lighting
from ibl_dr.evaluate.metrics import delta_e2000, region_mean
from ibl_dr.offline.folder import cache_key
from ibl_dr.render.frame import Lighting
from ibl_dr.render.mitsuba_check import reference_layer
from ibl_dr.scene.spec import load_scene

FRAME_SPP = 128


#: The reference's form for the metrics (:func:`ibl_dr.evaluate.differential.composite`): the ratio
# form : scales the frame's noise with the shading as the compositor does; the additive one (Debevec
#: 1998) is reported beside it (``additive_reference``).
FORM = "ratio"


def half_composites(pair, B) -> np.ndarray | None:
    """``(2, H, W, 3)``: the reference composites (:data:`FORM`) of the pair's two independent
    halves, its even and odd passes; None for a one-pass pair."""

    if pair.halves is None:
        return None
    return np.stack([DF.composite(pair.half(j), B, form=FORM) for j in (0, 1)])


def reference_noise(halves, regions, exposure) -> dict:
    """``{"object", "shadow"}``: the reference's own noise floor, the mean ΔE2000 between the
    composites of its two halves (:func:`half_composites`) over each region, / √2 (the ΔE of
    one half against the truth, for noise small against the signal); None where the region is
    empty or there are no halves."""

    if halves is None or len(halves) < 2:
        return {"object": None, "shadow": None}
    h0, h1 = (to_display(h, exposure=exposure) for h in halves[:2])
    dh = delta_e2000(h0, h1) / np.sqrt(2)
    return {name: region_mean(dh, regions[name]) for name in ("object", "shadow")}


def reference_task(state, *, scene_path: str, quick: bool, spp=None, passes=None):
    """``(ReferenceLayer, ReferencePair)`` of ``state``: the masks (Mitsuba ray tracing) and the
    converged crop renders with and without the objects (:func:`ibl_dr.evaluate.differential.
    render_pair`; ``spp`` per pass and at most ``passes`` passes, by default those of
    ``quick``). Needs only the scene, so it runs anywhere (a Dask worker, see
    :func:`ibl_dr.sequence.folder.run_tasks`)."""

    scene = load_scene(scene_path)
    truth = true_lighting(state)
    lit = Lighting(Pa=truth["Pa"], Pd=truth["Pd"], l=np.asarray(state.l), coeffs=None,
                   sun=state.sun_scale > 0)  # fmt: skip
    layer = reference_layer(scene, None, lit)  # the masks; the references are path-traced
    pair = DF.render_pair(
        scene, state, layer.virtual, layer.shadow_on_real,
        spp=spp or (128 if quick else 512), max_passes=passes or (2 if quick else 8), seed=3,
    )  # fmt: skip
    return layer, pair


def dr_sync() -> None:
    import drjit as dr

    dr.sync_thread()


@dataclass(frozen=True)
class Reference:
    """The converged reference composite ``R`` ``(H, W, 3)`` of a frame (the ratio form,
    :data:`FORM`) and ``R_additive`` (Debevec's form), with the masks the regions need
    (:class:`~ibl_dr.render.mitsuba_check.ReferenceLayer` fields ``virtual``,
    ``shadow_on_real``, ``labels``), its ``spp``, relative standard error ``rel_se``, and the
    two halves' composites ``R_half`` ``(2, H, W, 3)`` (its noise floor,
    :func:`reference_noise`; ``(0, H, W, 3)`` for a one-pass reference)."""

    R: np.ndarray
    R_additive: np.ndarray
    R_half: np.ndarray
    virtual: np.ndarray
    shadow_on_real: np.ndarray
    labels: np.ndarray
    spp: int
    rel_se: float

    @classmethod
    def from_pair(cls, layer, pair, B) -> Reference:
        """The reference of a :func:`reference_task` result ``(layer, pair)`` over the frame
        ``B`` (the composites in float64, as :func:`ibl_dr.evaluate.differential.composite`
        makes them)."""
        half = half_composites(pair, B)
        half = np.zeros((0, *B.shape)) if half is None else half
        return cls(
            DF.composite(pair, B, form=FORM), DF.composite(pair, B, form="additive"), half,
            layer.virtual, layer.shadow_on_real, layer.labels, pair.spp, pair.rel_se,
        )  # fmt: skip


def cached_reference(scene, state, B, *, spp, max_passes, cache) -> Reference:
    """The reference of ``state`` over the frame ``B`` (:func:`reference_task`: ``spp`` per
    pass up to ``max_passes`` passes), kept in ``cache`` (a folder) under a digest of the
    scene's files and the package version, the state, the sampling and the frame's pixels."""
    import hashlib
    import io

    # the scene's files (objects included) and the package version, the state, the sampling
    # REFERENCE_METHOD: how the pair is rendered and composited (a change re-renders)
    key = repr((REFERENCE_METHOD, cache_key(scene, "full"), state.key(), spp, max_passes,
                scene.camera.resolution))  # fmt: skip
    h = hashlib.sha1(key.encode())
    h.update(np.ascontiguousarray(B, dtype=np.float32).tobytes())
    f = Path(cache) / f"{scene.name}_{h.hexdigest()[:12]}.npz"
    if f.is_file():
        with np.load(f) as z:
            return Reference(**{k: z[k] for k in z.files if k not in ("spp", "rel_se")},
                             spp=int(z["spp"]), rel_se=float(z["rel_se"]))  # fmt: skip
    layer, pair = reference_task(
        state, scene_path=str(scene.file), quick=False, spp=spp, passes=max_passes
    )
    ref = Reference.from_pair(layer, pair, B)
    ref = dataclasses.replace(ref, R_half=ref.R_half.astype(np.float32))
    buf = io.BytesIO()
    np.savez_compressed(buf, **{k: np.asarray(v) for k, v in vars(ref).items()})
    f.parent.mkdir(parents=True, exist_ok=True)
    write_bytes_atomic(f, buf.getvalue())
    return ref


#: How the cached references are made: part of their cache key.
REFERENCE_METHOD = "sun and sky apart, multijitter; ratio and additive forms"
