"""The offline maps folder (``ibl-dr offline``'s output) and its one owner: the settings
profiles, the cache key, ``offline.json`` as a typed :class:`OfflineReport` (:func:`read_offline`,
:func:`write_offline`, :func:`check_offline_dir`) and the maps (:func:`load_map`).

A folder holds EXR maps (env-map ``(H, W, k)`` in the capture's texel layout, camera ``(h, w, k)``
in the camera's pixels; radiance in the capture's unit, albedo and weights unitless) and
``offline.json`` (format :data:`FORMAT_VERSION`, docs/OFFLINE.md "The offline folder").
The maps follow Jensen, Andersen & Madsen (2006), sec. 4."""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ibl_dr import __version__
from ibl_dr.core.exr import read_exr
from ibl_dr.core.io import write_json_atomic
from ibl_dr.scene.spec import Scene

#: The version of ``offline.json``'s layout (docs/OFFLINE.md); a file without a
#: ``format_version`` entry (written before it was recorded) is version 1.
FORMAT_VERSION = 1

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
        b_spp=64,
        b_camera_spp=32,
        truth_spp=1024,
        truth_passes=4,
        disc_rays=8,
        texture_size=1024,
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
        texture_size=256,
    ),
}
PROFILES["pipeline"] = {**PROFILES["full"], "c_gt_spp": 64, "truth_spp": 128, "truth_passes": 1,
                        "texture_size": 512}  # fmt: skip


def _file_hash(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()[:16]


#: Files under a scene folder that the maps may depend on: captures, textures, meshes and the
#: files meshes load (glTF buffers, OBJ materials).
HASHED_SUFFIXES = (
    ".exr", ".png", ".glb", ".gltf", ".obj", ".ply", ".stl", ".bin", ".mtl", ".jpg", ".jpeg"
)  # fmt: skip


def mesh_dependencies(mesh: Path) -> list[Path]:
    """The files a mesh file loads besides itself: a ``.gltf``'s external buffers and images,
    an ``.obj``'s ``mtllib`` files (paths relative to the mesh's folder; data URIs skipped)."""
    out: list[Path] = []
    try:
        if mesh.suffix.lower() == ".gltf":
            doc = json.loads(mesh.read_text(encoding="utf-8"))
            uris = [b.get("uri") for k in ("buffers", "images") for b in doc.get(k, [])]
            out = [mesh.parent / u for u in uris if u and not u.startswith("data:")]
        elif mesh.suffix.lower() == ".obj":
            lines = mesh.read_text(encoding="utf-8", errors="replace").splitlines()
            out = [
                mesh.parent / w for ln in lines if ln.startswith("mtllib") for w in ln.split()[1:]
            ]
    except (OSError, ValueError, AttributeError):
        return []
    return [p for p in out if p.is_file()]


def scene_files(scene: Scene) -> list[Path]:
    """Every file the offline maps of ``scene`` read, in the cache key's order: the files under
    the scene folder with a :data:`HASHED_SUFFIXES` suffix (sorted), then the other files the
    scene references (capture, meshes, textures, also outside its folder) and its meshes load."""
    inside = [p for p in sorted(scene.root.rglob("*")) if p.is_file()]
    inside = [p for p in inside if p.suffix.lower() in HASHED_SUFFIXES]
    meshes = [s.mesh_file for s in scene.surfaces] + [v.mesh_file for v in scene.virtual_objects]
    meshes = [Path(m) for m in meshes if m is not None]
    textures = [s.albedo_truth.texture for s in scene.surfaces if s.albedo_truth is not None]
    refs = [Path(scene.capture.file), *meshes, *(Path(t) for t in textures if t is not None)]
    refs += [d for m in meshes for d in mesh_dependencies(m)]
    seen = {p.resolve() for p in inside}
    return inside + sorted({p.resolve() for p in refs if p.is_file()} - seen)


def cache_key(scene: Scene, profile: str) -> str:
    """Hash of everything the maps depend on: scene file, capture, meshes (and the buffers
    they load), textures, settings, package version (:func:`scene_files`)."""
    h = hashlib.sha256()
    h.update(scene.file.read_bytes())
    for p in scene_files(scene):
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


# --------------------------------------------------------------------------- offline.json


def _t3(v) -> tuple[float, float, float]:
    return tuple(float(x) for x in v)


@dataclass(frozen=True)
class SkyRecord:
    """``offline.json: sky``: the capture's sky without its sun, completed where the scene hides
    it (docs/SKIES.md). ``Pa`` RGB horizontal irradiance (the capture's unit); the Hosek–Wilkie
    fit: ``turbidity``, per-channel ``scale``, ``log_rms`` over the seen sky;
    ``completion_log_rms``; ``seen_fraction`` of ``Pa`` that comes from seen texels."""

    Pa: tuple[float, float, float]
    turbidity: float
    scale: tuple[float, float, float]
    log_rms: float
    completion_log_rms: float
    seen_fraction: float

    @classmethod
    def from_json(cls, d: dict) -> SkyRecord:
        return cls(
            Pa=_t3(d["Pa"]),
            turbidity=float(d["fit_turbidity"]),
            scale=_t3(d["fit_scale"]),
            log_rms=float(d["fit_log_rms"]),
            completion_log_rms=float(d["completion_log_rms"]),
            seen_fraction=float(d["seen_fraction"]),
        )


@dataclass(frozen=True)
class SunRecord:
    """``offline.json: sun``: ``l`` (3,) the solar model's unit vector to the sun at the capture
    time (world frame, +Y up) and its ``elevation_deg``/``azimuth_deg``; ``Pd`` RGB normal
    irradiance and where it came from (``Pd_source``); ``clipped``: the capture's sun is;
    ``detection`` the JSON of :class:`ibl_dr.offline.capture_sun.SunDetection`."""

    l: np.ndarray
    elevation_deg: float
    azimuth_deg: float
    Pd: tuple[float, float, float]
    Pd_source: str
    clipped: bool
    detection: dict = field(repr=False)

    @classmethod
    def from_json(cls, d: dict) -> SunRecord:
        return cls(
            l=np.asarray(d["model_direction"], dtype=np.float64),
            elevation_deg=float(d["model_elevation_deg"]),
            azimuth_deg=float(d["model_azimuth_deg"]),
            Pd=_t3(d.get("Pd", (0.0, 0.0, 0.0))),
            Pd_source=str(d.get("Pd_source", "")),
            clipped=bool(d.get("clipped", False)),
            detection=dict(d.get("detection") or {}),
        )


@dataclass(frozen=True)
class AlbedoRecord:
    """``offline.json: albedo``: ``surface_mean`` per surface name the inverse-GI albedo (RGB
    median over its fitted texels; ``albedo_prior`` or ``None`` for an unseen surface);
    ``history`` the inverse GI's per-iteration record; the errors against the scene's true
    albedo (``None`` without one): ``naive_error``, ``inverse_gi_error`` (mean |Δρ|/ρ)."""

    surface_mean: dict
    history: tuple = ()
    naive_error: float | None = None
    inverse_gi_error: float | None = None

    @classmethod
    def from_json(cls, d: dict) -> AlbedoRecord:
        inv = d["inverse_gi"]
        return cls(
            surface_mean=dict(inv["surface_mean"]),
            history=tuple(inv.get("history", ())),
            naive_error=(d.get("naive") or {}).get("mean_abs_rel_error"),
            inverse_gi_error=inv.get("mean_abs_rel_error"),
        )


_SECTIONS = {"sky": SkyRecord, "sun": SunRecord, "albedo": AlbedoRecord}


@dataclass(frozen=True)
class OfflineReport:
    """``offline.json`` of an offline folder, typed (docs/OFFLINE.md, "The offline folder").

    ``scene`` name; ``profile`` (:data:`PROFILES`) and ``cache_key`` (:func:`cache_key`) it was
    made with; ``format_version`` (:data:`FORMAT_VERSION`); the sections later stages read —
    ``sky``, ``sun``, ``albedo`` (``None`` where the file lacks them: :meth:`require`),
    ``sky_weight`` (per sky, the timings and errors of ``c``), ``capture_shape`` ``(H, W)`` of
    the capture; ``outputs`` the files written; ``json`` the whole file as read."""

    scene: str | None
    profile: str | None = None
    cache_key: str | None = None
    format_version: int = FORMAT_VERSION
    sky: SkyRecord | None = None
    sun: SunRecord | None = None
    albedo: AlbedoRecord | None = None
    sky_weight: dict = field(default_factory=dict, repr=False)
    capture_shape: tuple[int, int] | None = None
    outputs: tuple[str, ...] = ()
    json: dict = field(default_factory=dict, repr=False, compare=False)

    @classmethod
    def from_json(cls, d: dict) -> OfflineReport:
        """Typed view of an ``offline.json`` dict; a missing section stays ``None``."""
        sec = {k: c.from_json(d[k]) if k in d else None for k, c in _SECTIONS.items()}
        shape = (d.get("capture") or {}).get("shape")
        return cls(
            scene=d.get("scene"),
            profile=d.get("profile"),
            cache_key=d.get("cache_key"),
            format_version=int(d.get("format_version", 1)),
            **sec,
            sky_weight={
                k: v for k, v in (d.get("sky_weight") or {}).items() if isinstance(v, dict)
            },
            capture_shape=(int(shape[0]), int(shape[1])) if shape else None,
            outputs=tuple(d.get("outputs", ())),
            json=d,
        )

    def require(self, *sections: str) -> OfflineReport:
        """``self``, after checking that the named sections (``sky``, ``sun``, ``albedo``,
        ``capture_shape``) are there; :class:`KeyError` naming the first missing one."""
        for name in sections:
            if getattr(self, name) is None:
                raise KeyError("capture.shape" if name == "capture_shape" else name)
        return self


def read_offline(offline_dir) -> OfflineReport:
    """The :class:`OfflineReport` of ``offline_dir``'s ``offline.json``. Raises
    :class:`FileNotFoundError` when it is missing, :class:`ValueError` when it is unreadable,
    not a JSON object or of a newer :data:`FORMAT_VERSION`."""
    f = Path(offline_dir) / "offline.json"
    if not f.is_file():
        raise FileNotFoundError(f"{f}: missing; run `ibl-dr offline SCENE --out {f.parent}`")
    try:
        d = json.loads(f.read_text())
    except (OSError, ValueError) as exc:
        raise ValueError(f"{f}: unreadable ({exc})") from exc
    if not isinstance(d, dict):
        raise ValueError(f"{f}: not a JSON object")
    try:
        rep = OfflineReport.from_json(d)
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        raise ValueError(f"{f}: malformed ({type(exc).__name__}: {exc})") from exc
    if rep.format_version > FORMAT_VERSION:
        raise ValueError(
            f"{f}: format {rep.format_version}, newer than this version reads ({FORMAT_VERSION})"
        )
    return rep


def write_offline(offline_dir, report: dict) -> dict:
    """Write ``report`` (the ``offline.json`` dict of a run) atomically into ``offline_dir``,
    with ``format_version`` first; returns what was written."""
    d = {"format_version": FORMAT_VERSION, **report}
    write_json_atomic(Path(offline_dir) / "offline.json", d)
    return d


def cached_report(offline_dir, key: str) -> dict | None:
    """The ``offline.json`` dict of ``offline_dir`` marked ``cached`` when it was made with
    cache key ``key`` and every output it lists is there, else ``None``."""
    d = Path(offline_dir)
    f = d / "offline.json"
    if not f.is_file():
        return None
    prev = json.loads(f.read_text())
    if prev.get("cache_key") == key and all((d / o).is_file() for o in prev["outputs"]):
        prev["cached"] = True
        return prev
    return None


def check_offline_dir(scene: Scene, offline_dir, *, check_cache_key: bool = True) -> OfflineReport:
    """The :class:`OfflineReport` of ``offline_dir`` after checking that the folder holds every
    map the estimate reads (:data:`OFFLINE_FILES`) and was made for ``scene``.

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
        rep = read_offline(d)
    except ValueError as exc:
        raise ValueError(f"{exc}; {hint}") from exc
    if rep.scene != scene.name:
        raise ValueError(f"{d}: offline maps of scene {rep.scene!r}, not {scene.name!r}; {hint}")
    if check_cache_key and rep.cache_key is not None and rep.profile in PROFILES:
        if rep.cache_key != (key := cache_key(scene, rep.profile)):
            raise ValueError(
                f"{d}: offline maps are stale (cache key {rep.cache_key} ≠ {key}: {scene.file}, "
                f"its files or the package changed since); {hint}"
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
