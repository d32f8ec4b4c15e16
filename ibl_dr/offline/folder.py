"""The offline maps folder (``ibl-dr offline``'s output): its settings profiles, its cache key,
and the check that a folder holds the maps the per-frame stages read, made for the scene."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np

from ibl_dr import __version__
from ibl_dr.core.exr import read_exr
from ibl_dr.scene.spec import Scene

#: Settings of a full run, of the per-frame pipeline's maps alone (``pipeline``: the demo) and
#: of ``--quick`` (tests, CI).
PROFILES = {
    "full": dict(
        inverse_spp=32,
        inverse_iterations=8,
        inverse_budget_s=60.0,
        inverse_max_depth=12,
        c_gt_spp=1024,
        c_fast_rays=64,
        b_spp=256,
        b_camera_spp=64,
        truth_spp=1024,
        truth_passes=4,
        disc_rays=8,
    ),
    "quick": dict(
        inverse_spp=8,
        inverse_iterations=3,
        inverse_budget_s=20.0,
        inverse_max_depth=6,
        c_gt_spp=64,
        c_fast_rays=16,
        b_spp=32,
        b_camera_spp=8,
        truth_spp=64,
        truth_passes=1,
        disc_rays=4,
    ),
}
PROFILES["pipeline"] = {**PROFILES["full"], "c_gt_spp": 64, "truth_spp": 128, "truth_passes": 1}


def _file_hash(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()[:16]


def cache_key(scene: Scene, profile: str) -> str:
    """Hash of everything the maps depend on: scene file, capture, meshes/textures, settings,
    package version."""
    h = hashlib.sha256()
    h.update(scene.file.read_bytes())
    for p in sorted(scene.root.rglob("*")):
        if p.is_file() and p.suffix.lower() in (".exr", ".png", ".glb", ".gltf", ".obj", ".ply"):
            h.update(p.name.encode())
            h.update(_file_hash(p).encode())
    h.update(json.dumps(PROFILES[profile], sort_keys=True).encode())
    h.update(__version__.encode())
    return h.hexdigest()[:20]


def load_map(out: Path, name: str) -> np.ndarray:
    """Read back one of the maps ``run_offline`` wrote."""
    return read_exr(out / f"{name}.exr", negative="keep")


def run_offline_hint(scene: Scene, offline_dir: Path) -> str:
    return f"run `ibl-dr offline {scene.root} --out {offline_dir}` first"


def check_offline_dir(scene: Scene, offline_dir, *, check_cache_key: bool = True) -> dict:
    """The ``offline.json`` of ``offline_dir`` after checking that the folder holds every map
    the estimate reads (:data:`OFFLINE_FILES`) and was made for ``scene``.

    A missing folder or file raises :class:`FileNotFoundError` naming it and saying to run
    ``ibl-dr offline``; maps of another scene (``offline.json: scene``) or of an older version
    of this one (``cache_key``: scene file, capture, meshes, textures, settings, package
    version) raise :class:`ValueError`."""
    d = Path(offline_dir)
    hint = run_offline_hint(scene, d)
    if not d.is_dir():
        raise FileNotFoundError(f"{d}: no offline maps (no such folder); {hint}")
    missing = [f for f in OFFLINE_FILES if not (d / f).is_file()]
    if missing:
        raise FileNotFoundError(
            f"{d}: offline maps incomplete, missing {', '.join(missing)}; {hint}"
        )
    try:
        rep = json.loads((d / "offline.json").read_text())
    except (OSError, ValueError) as exc:
        raise ValueError(f"{d / 'offline.json'}: unreadable ({exc}); {hint}") from exc
    if not isinstance(rep, dict):
        raise ValueError(f"{d / 'offline.json'}: not a JSON object; {hint}")
    if rep.get("scene") != scene.name:
        raise ValueError(
            f"{d}: offline maps of scene {rep.get('scene')!r}, not {scene.name!r}; {hint}"
        )
    if check_cache_key and "cache_key" in rep and rep.get("profile"):
        if rep["profile"] in PROFILES and rep["cache_key"] != cache_key(scene, rep["profile"]):
            raise ValueError(
                f"{d}: offline maps are stale (cache key {rep['cache_key']} ≠ "
                f"{cache_key(scene, rep['profile'])}: {scene.file}, its files or the package "
                f"changed since); {hint}"
            )
    return rep


#: What :func:`ibl_dr.perframe.samples.load_camera_maps` reads from an offline folder.
OFFLINE_FILES = (
    "offline.json",
    "camera_position.exr",
    "camera_normal.exr",
    "camera_surface_id.exr",
    "camera_diffuse.exr",
    "camera_albedo.exr",
    "camera_sky_weight.exr",
    "albedo_inverse_gi.exr",
    "envmap_surface_id.exr",
)
