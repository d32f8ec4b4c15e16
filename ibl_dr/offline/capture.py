"""The scene's HDR capture read as an equirect radiance map, with its file's pixel report."""

from __future__ import annotations

from ibl_dr.core.exr import read_exr_with_report
from ibl_dr.scene.spec import Scene, SceneError


def read_capture(scene: Scene):
    """The capture as float32 ``(H, W, 3)`` with negatives (lossy-compression ringing) repaired
    to 0 and counted; NaN/inf are an error. Checks the size against ``capture.resolution``."""
    L, report = read_exr_with_report(scene.capture.file, nonfinite="raise", negative="repair")
    if L.ndim != 3 or L.shape[2] < 3:
        raise SceneError(f"{scene.capture.file}: capture must be RGB, got shape {L.shape}")
    L = L[..., :3]
    H, W = L.shape[:2]
    if scene.capture.resolution and tuple(scene.capture.resolution) != (W, H):
        raise SceneError(
            f"{scene.file}: capture.resolution {list(scene.capture.resolution)} does not match "
            f"{scene.capture.file.name} ({W}×{H})"
        )
    if W != 2 * H:
        raise SceneError(f"{scene.capture.file}: {W}×{H} is not a 2:1 equirect map")
    return L, report
