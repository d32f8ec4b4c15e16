"""Scene folders: ``scene.toml`` loading and validation into frozen dataclasses.

A scene is a folder holding ``scene.toml`` and the files it names (paths relative to the
folder). Every key, its unit and default is documented in ``docs/SCENES.md``; this module is the
implementation. Lengths are metres (keys end in ``_m``), angles degrees (``_deg``), albedo is
linear RGB in [0, 1]. Every error is a :class:`SceneError` naming the file and the key path
(``scene.toml: surfaces[2].size_m: ...``); unknown keys are errors (with a suggestion), so a
misspelt or unit-less key never silently falls back to a default.
"""

from __future__ import annotations

import functools
import logging
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ibl_dr.core.conventions import look_at
from ibl_dr.core.geometry import TriangleMesh, box, cylinder, pose_matrix, quad
from ibl_dr.core.mesh_io import MeshError, MeshMaterial, load_mesh, mesh_material, vertex_albedo
from ibl_dr.scene.fields import (
    SceneError,
    Table,
    boolean,
    file_path,
    int_vector,
    integer,
    list_of_tables,
    matrix4,
    number,
    raw,
    rgb,
    string,
    vector,
)
from ibl_dr.scene.sun import Site, direction_from_angles, parse_time, sun_position, sun_positions

log = logging.getLogger(__name__)

FORMAT_VERSION = 1
PRIMITIVES = ("box", "quad", "cylinder")


# --------------------------------------------------------------------------- dataclasses


@dataclass(frozen=True)
class Albedo:
    """Diffuse albedo: a constant linear RGB ``value`` or a ``texture`` (8-bit PNG holding
    *linear* values /255, or EXR) repeating every ``texture_size_m`` metres."""

    value: tuple[float, float, float] | None = None
    texture: Path | None = None
    texture_size_m: tuple[float, float] = (1.0, 1.0)


@dataclass(frozen=True)
class Primitive:
    kind: str
    params: dict

    def mesh(self, tex_size_m=(1.0, 1.0)) -> TriangleMesh:
        p = self.params
        if self.kind == "box":
            return box(
                p["center_m"],
                p["size_m"],
                yaw_deg=p["yaw_deg"],
                tex_size_m=tex_size_m,
                bottom=p["bottom"],
            )
        if self.kind == "quad":
            return quad(
                p["center_m"],
                p["size_m"],
                normal=p["normal"],
                yaw_deg=p["yaw_deg"],
                tex_size_m=tex_size_m,
            )
        return cylinder(
            p["base_center_m"],
            p["radius_m"],
            p["height_m"],
            segments=p["segments"],
            caps=p["caps"],
            tex_size_m=tex_size_m,
        )


@dataclass(frozen=True)
class Pose:
    translation_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rotation_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    scale: float = 1.0

    def matrix(self) -> np.ndarray:
        """4×4 ``world_from_object``."""
        return pose_matrix(self.translation_m, self.rotation_deg, self.scale)


@dataclass(frozen=True)
class Surface:
    """One part of the real-scene model. ``diffuse``: usable for illumination estimation.
    ``albedo_truth`` is read only by evaluation and by scripts that synthesise captures."""

    name: str
    primitive: Primitive | None
    mesh_file: Path | None
    pose: Pose
    diffuse: bool
    albedo_truth: Albedo | None
    albedo_prior: tuple[float, float, float] | None
    caster: bool


@dataclass(frozen=True)
class VirtualObject:
    """A virtual object: ``albedo`` its diffuse RGB — the scene's ``albedo``, else its mesh
    file's material: ``material`` (:class:`~ibl_dr.core.mesh_io.MeshMaterial`) when that varies
    over the surface (a base-colour texture, vertex colours), ``albedo`` then its area-weighted
    mean (what the interreflection terms use)."""

    name: str
    mesh_file: Path
    pose: Pose
    anchor: str
    albedo: tuple[float, float, float]
    material: MeshMaterial | None = None


@dataclass(frozen=True)
class Capture:
    """The HDR environment map (EXR or Radiance ``.hdr``) captured at ``position_m`` at ``time``
    (UTC). ``resolution`` ``(W, H)``: the working size it is resampled to (``None``: the file's).
    ``north_deg``: the azimuth (clockwise from north) its column u = 0 looks at; ``None`` when
    ``north_deg = "sun"`` (fitted from the sun in the capture, :mod:`ibl_dr.offline.capture`)."""

    file: Path
    position_m: tuple[float, float, float]
    time: Any
    resolution: tuple[int, int] | None
    truth: dict = field(default_factory=dict)
    north_deg: float | None = 0.0


@dataclass(frozen=True)
class Camera:
    """Pinhole camera: ``resolution = (width, height)`` px, focal lengths / principal point in
    px, ``world_from_camera`` 4×4 (OpenGL camera axes: looks down −Z, +Y up)."""

    resolution: tuple[int, int]
    fx: float
    fy: float
    cx: float
    cy: float
    world_from_camera: np.ndarray

    @property
    def vfov_deg(self) -> float:
        return float(np.degrees(2 * np.arctan(self.resolution[1] / (2 * self.fy))))


@dataclass(frozen=True)
class ProbeRegion:
    min_m: tuple[float, float, float]
    max_m: tuple[float, float, float]
    spacing_m: tuple[float, float, float]

    def grid_shape(self) -> tuple[int, int, int]:
        ext = np.asarray(self.max_m) - np.asarray(self.min_m)
        return tuple(int(k) for k in np.floor(ext / np.asarray(self.spacing_m) + 1e-9) + 1)

    def grid_max_m(self) -> np.ndarray:
        """The far corner of the probe grid (m): ``min_m`` + (shape − 1)·spacing, ≤ ``max_m``."""
        n = np.asarray(self.grid_shape()) - 1
        return np.asarray(self.min_m) + n * np.asarray(self.spacing_m)


@dataclass(frozen=True)
class EvaluateState:
    """One ``[[evaluate.states]]`` entry: ``label``; ``time`` (UTC) of the frame; ``sun_scale``,
    ``sky_scale`` (a cloud over the sun: sun < 1); ``sky``: another sky's
    ``[capture.truth]``-like table, or ``None`` for the scene's own (docs/SCENES.md)."""

    label: str
    time: Any
    sun_scale: float = 1.0
    sky_scale: float = 1.0
    sky: dict | None = None


@dataclass(frozen=True)
class Scene:
    root: Path
    file: Path
    name: str
    description: str
    site: Site
    capture: Capture
    camera: Camera | None
    surfaces: tuple[Surface, ...]
    virtual_objects: tuple[VirtualObject, ...]
    probes: ProbeRegion | None
    evaluate_states: tuple[EvaluateState, ...] = ()

    def require(self, section: str, who: str) -> None:
        """:class:`SceneError` naming ``[camera]`` / ``[probes]`` when ``who`` (a command or
        step) needs that optional section and the scene has none."""
        if getattr(self, section) is None:
            need = {"camera": "the calibrated AR camera", "probes": "the probe region"}[section]
            raise SceneError(
                f"{self.file}: [{section}]: missing; {who} needs {need} (docs/SCENES.md; "
                "the offline albedo step runs without it)"
            )

    def surface(self, name: str) -> Surface:
        for s in self.surfaces:
            if s.name == name:
                return s
        raise KeyError(f"{self.file}: no surface named {name!r}")


# --------------------------------------------------------------------------- sections


def _site(t: Table) -> Site:
    t.allow("latitude_deg", "longitude_deg", "altitude_m", "timezone")
    lat = t.get("latitude_deg", number, lo=-90, hi=90)
    lon = t.get("longitude_deg", number, lo=-180, hi=180)
    alt = t.get("altitude_m", number, 0.0, lo=-500, hi=9000)
    tz = t.get("timezone", string, "UTC")
    t.finish()
    try:
        return Site(latitude_deg=lat, longitude_deg=lon, altitude_m=alt, timezone=tz)
    except ValueError as e:
        t.fail(str(e), "timezone")


def _capture(t: Table, root: Path, site: Site, require_file: bool) -> Capture:
    t.allow("file", "position_m", "time", "resolution", "north_deg", "truth")
    file = t.get("file", file_path, root=root, must_exist=require_file)
    pos = t.get("position_m", vector, unit=" (metres)")
    raw_time = t.get("time", raw)
    try:
        time = parse_time(raw_time, site)
    except (ValueError, TypeError) as e:
        t.fail(f"not an ISO-8601 time: {e}", "time")
    res = t.get("resolution", int_vector, None, lo=2, unit=" (width, height in pixels)")
    if res is not None:
        if res[0] != 2 * res[1]:
            t.fail(f"equirect capture must be 2:1 (width = 2·height), got {res}", "resolution")
    north = t.get("north_deg", raw, 0.0)
    if isinstance(north, str) and north != "sun":
        t.fail(f'expected degrees (a number) or "sun", got {north!r}', "north_deg")
    if north != "sun":
        north = t.get("north_deg", number, 0.0, lo=-360.0, hi=360.0)
    truth = t.get("truth", raw, {})
    if not isinstance(truth, dict):
        t.fail("expected a table", "truth")
    t.finish()
    return Capture(
        file=file, position_m=pos, time=time, resolution=res, truth=dict(truth),
        north_deg=None if north == "sun" else float(north),
    )  # fmt: skip


def _camera(t: Table) -> Camera:
    t.allow("resolution", "vfov_deg", "intrinsics", "world_from_camera", "look_at")
    w, h = t.get("resolution", int_vector, unit=" (width, height in pixels)")
    has_fov, has_k = t.has("vfov_deg"), t.has("intrinsics")
    if has_fov == has_k:
        t.fail("give exactly one of vfov_deg or intrinsics", "vfov_deg")
    if has_fov:
        vfov = t.get("vfov_deg", number, lo=1.0, hi=170.0)
        fy = h / (2 * np.tan(np.radians(vfov) / 2))
        fx, cx, cy = fy, w / 2, h / 2
    else:
        k = t.sub("intrinsics").allow("fx", "fy", "cx", "cy")
        fx = k.get("fx", number, lo=0, lo_open=True)
        fy = k.get("fy", number, lo=0, lo_open=True)
        cx = k.get("cx", number, w / 2, lo=0, hi=w)
        cy = k.get("cy", number, h / 2, lo=0, hi=h)
        k.finish()
    has_m, has_la = t.has("world_from_camera"), t.has("look_at")
    if has_m == has_la:
        t.fail("give exactly one of world_from_camera or look_at", "world_from_camera")
    if has_m:
        wfc = t.get("world_from_camera", matrix4)
    else:
        la = t.sub("look_at").allow("eye_m", "target_m", "up")
        eye = la.get("eye_m", vector, unit=" (metres)")
        target = la.get("target_m", vector, unit=" (metres)")
        up = la.get("up", vector, (0.0, 1.0, 0.0))
        la.finish()
        try:
            wfc = look_at(eye, target, up)
        except ValueError as e:
            la.fail(str(e))
    t.finish()
    return Camera(resolution=(w, h), fx=fx, fy=fy, cx=cx, cy=cy, world_from_camera=wfc)


def _pose(t: Table | None) -> Pose:
    if t is None:
        return Pose()
    t.allow("translation_m", "rotation_deg", "scale")
    pose = Pose(
        translation_m=t.get("translation_m", vector, (0.0, 0.0, 0.0), unit=" (metres)"),
        rotation_deg=t.get("rotation_deg", vector, (0.0, 0.0, 0.0), unit=" (degrees)"),
        scale=t.get("scale", number, 1.0, lo=0, lo_open=True),
    )
    t.finish()
    return pose


def _primitive(t: Table) -> Primitive:
    kind = t.get("type", string, choices=PRIMITIVES)
    t.allow(
        "type",
        *{
            "box": ("center_m", "size_m", "yaw_deg", "bottom"),
            "quad": ("center_m", "size_m", "normal", "yaw_deg"),
            "cylinder": ("base_center_m", "radius_m", "height_m", "segments", "caps"),
        }[kind],
    )
    pos = {"lo": 0, "lo_open": True}
    if kind == "box":
        p = dict(
            center_m=t.get("center_m", vector, unit=" (metres)"),
            size_m=t.get("size_m", vector, unit=" (metres)", **pos),
            yaw_deg=t.get("yaw_deg", number, 0.0),
            bottom=t.get("bottom", boolean, True),
        )
    elif kind == "quad":
        p = dict(
            center_m=t.get("center_m", vector, unit=" (metres)"),
            size_m=t.get("size_m", vector, n=2, unit=" (metres)", **pos),
            normal=t.get("normal", vector, (0.0, 1.0, 0.0)),
            yaw_deg=t.get("yaw_deg", number, 0.0),
        )
        if np.linalg.norm(p["normal"]) < 1e-9:
            t.fail("normal must not be zero", "normal")
    else:
        p = dict(
            base_center_m=t.get("base_center_m", vector, unit=" (metres)"),
            radius_m=t.get("radius_m", number, **pos),
            height_m=t.get("height_m", number, **pos),
            segments=t.get("segments", integer, 24, lo=3),
            caps=t.get("caps", boolean, True),
        )
    t.finish()
    return Primitive(kind, p)


def _albedo(t: Table, root: Path) -> Albedo:
    t.allow("value", "texture", "texture_size_m")
    has_v, has_t = t.has("value"), t.has("texture")
    if has_v == has_t:
        t.fail("give exactly one of value or texture", "value")
    value = t.get("value", rgb, None)
    tex = t.get("texture", file_path, None, root=root)
    if tex is not None and tex.suffix.lower() not in (".png", ".exr"):
        t.fail(f"texture must be .png (linear 8-bit) or .exr, got {tex.name!r}", "texture")
    size = t.get("texture_size_m", vector, (1.0, 1.0), n=2, lo=0, lo_open=True, unit=" (metres)")
    t.finish()
    return Albedo(value=value, texture=tex, texture_size_m=size)


def _surface(t: Table, root: Path) -> Surface:
    t.allow(
        "name", "primitive", "mesh", "pose", "diffuse", "albedo_truth", "albedo_prior", "caster"
    )
    name = t.get("name", string)
    has_p, has_m = t.has("primitive"), t.has("mesh")
    if has_p == has_m:
        t.fail("give exactly one of primitive or mesh", "primitive")
    prim = _primitive(t.sub("primitive")) if has_p else None
    mesh = t.get("mesh", file_path, None, root=root)
    pose = _pose(t.sub("pose", None))
    diffuse = t.get("diffuse", boolean, True)
    at = t.sub("albedo_truth", None)
    truth = _albedo(at, root) if at else None
    prior = t.get("albedo_prior", rgb, None)
    caster = t.get("caster", boolean, True)
    t.finish()
    return Surface(
        name=name,
        primitive=prim,
        mesh_file=mesh,
        pose=pose,
        diffuse=diffuse,
        albedo_truth=truth,
        albedo_prior=prior,
        caster=caster,
    )


def _virtual(t: Table, root: Path) -> VirtualObject:
    t.allow("name", "mesh", "pose", "anchor", "albedo")
    name = t.get("name", string)
    mesh = t.get("mesh", file_path, root=root)
    pose = _pose(t.sub("pose", None))
    anchor = t.get("anchor", string, "origin", choices=("origin", "base"))
    albedo = t.get("albedo", rgb, None)
    t.finish()
    material = None
    if albedo is None:
        try:
            albedo, material = _mesh_albedo(str(mesh), mesh.stat().st_mtime_ns)
        except MeshError as e:
            t.fail(str(e), "mesh")
    return VirtualObject(name=name, mesh_file=mesh, pose=pose, anchor=anchor, albedo=albedo,
                         material=material)  # fmt: skip


#: A virtual object's albedo when neither the scene nor its mesh file gives one.
DEFAULT_OBJECT_ALBEDO = (0.6, 0.6, 0.6)


@functools.lru_cache(maxsize=16)
def _mesh_albedo(
    path: str, mtime_ns: int
) -> tuple[tuple[float, float, float], MeshMaterial | None]:
    """``(mean albedo, material or None)`` of a mesh file (:class:`VirtualObject`)."""
    m = load_mesh(path)
    mat = mesh_material(m, path)
    if mat is None:
        return DEFAULT_OBJECT_ALBEDO, None
    if not mat.varies:
        return mat.factor, None
    rho = vertex_albedo(mat, len(m.vertices))
    w = np.zeros(len(m.vertices))
    np.add.at(w, np.asarray(m.faces).ravel(), np.repeat(m.area_faces / 3.0, 3))
    mean = (rho * w[:, None]).sum(0) / max(w.sum(), 1e-30)
    return tuple(float(x) for x in mean), mat


def _probes(t: Table) -> ProbeRegion:
    t.allow("min_m", "max_m", "spacing_m")
    lo = t.get("min_m", vector, unit=" (metres)")
    hi = t.get("max_m", vector, unit=" (metres)")
    sp = t.get("spacing_m", raw)
    if isinstance(sp, int | float) and not isinstance(sp, bool):
        sp = [sp, sp, sp]
    sp = vector(t, "spacing_m", sp, lo=0, lo_open=True, unit=" (metres)")
    if any(b <= a for a, b in zip(lo, hi, strict=True)):
        t.fail(f"max_m {list(hi)} must exceed min_m {list(lo)} on every axis", "max_m")
    t.finish()
    return ProbeRegion(min_m=lo, max_m=hi, spacing_m=sp)


def load_scene(path: str | Path, *, require_capture: bool = True) -> Scene:
    """Load and validate a scene folder (or its ``scene.toml``). Raises :class:`SceneError`.

    ``require_capture=False`` accepts a capture file that does not exist yet (for the script that
    renders it)."""
    p = Path(path)
    file = p / "scene.toml" if p.is_dir() else p
    if not file.is_file():
        raise SceneError(f"{file}: scene file not found")
    try:
        data = tomllib.loads(file.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise SceneError(f"{file}: not valid TOML: {e}") from e
    root = file.parent.resolve()
    top = Table(data, "", file).allow(
        "format",
        "name",
        "description",
        "site",
        "capture",
        "camera",
        "surfaces",
        "virtual_objects",
        "probes",
        "evaluate",
    )
    fmt = top.get("format", integer, FORMAT_VERSION)
    if fmt != FORMAT_VERSION:
        top.fail(f"unsupported scene format {fmt} (this version reads {FORMAT_VERSION})", "format")
    name = top.get("name", string)
    desc = top.get("description", string, "")
    site = _site(top.sub("site"))
    capture = _capture(top.sub("capture"), root, site, require_capture)
    camera = _camera(t) if (t := top.sub("camera", None)) is not None else None
    surfaces = tuple(_surface(t, root) for t in list_of_tables(top, "surfaces", True))
    names = [s.name for s in surfaces]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        top.fail(f"duplicate surface names {dup}", "surfaces")
    virtuals = tuple(_virtual(t, root) for t in list_of_tables(top, "virtual_objects", False))
    probes = _probes(t) if (t := top.sub("probes", None)) is not None else None
    states = _evaluate(t, site, capture) if (t := top.sub("evaluate", None)) is not None else ()
    top.finish()
    return Scene(
        root=root,
        file=file,
        name=name,
        description=desc,
        site=site,
        capture=capture,
        camera=camera,
        surfaces=surfaces,
        virtual_objects=virtuals,
        probes=probes,
        evaluate_states=states,
    )


#: How far (degrees) the solar model's sun may stay from a state's ``sun_*_deg`` direction.
MAX_STATE_SUN_GAP_DEG = 1.0


def _state_time(t: Table, site: Site, capture: Capture):
    """A state's ``time`` (``HH:MM`` on the capture day, or ISO 8601)."""
    text = t.get("time", string)
    if len(text) <= 5 and ":" in text:  # a clock time on the capture day
        text = f"{capture.time.tz_convert(site.timezone).date().isoformat()}T{text}:00"
    try:
        return parse_time(text, site)
    except (ValueError, TypeError) as e:
        t.fail(f"not a clock time (HH:MM) or ISO-8601 time: {e}", "time")


def _time_of_sun(t: Table, site: Site, capture: Capture):
    """The minute of the capture day when the solar model's sun is nearest the state's
    ``sun_elevation_deg``, ``sun_azimuth_deg`` (the pipeline takes the sun from the time, as a
    camera frame's timestamp gives it); an error when it stays over
    :data:`MAX_STATE_SUN_GAP_DEG` away all day."""
    el = t.get("sun_elevation_deg", number, lo=0.0, hi=90.0, lo_open=True)
    az = t.get("sun_azimuth_deg", number, lo=-360.0, hi=360.0)
    day = capture.time.tz_convert(site.timezone).normalize()
    times = pd.date_range(day, day + pd.Timedelta(days=1), freq="1min", inclusive="left")
    d = sun_positions(site, times).direction
    want = direction_from_angles(el, az)
    gap = np.degrees(np.arccos(np.clip(d @ want, -1.0, 1.0)))
    k = int(np.argmin(gap))
    if gap[k] > MAX_STATE_SUN_GAP_DEG:
        msg = (f"the sun does not come within {MAX_STATE_SUN_GAP_DEG:g}° of elevation {el:g}°, "
               f"azimuth {az:g}° on the capture day ({day.date()}) at the site: nearest "
               f"{gap[k]:.1f}° away at {times[k].strftime('%H:%M')}")  # fmt: skip
        t.fail(msg, "sun_elevation_deg")
    return times[k].tz_convert("UTC")


def _evaluate_state(t: Table, site: Site, capture: Capture) -> EvaluateState:
    t.allow("label", "time", "sun_elevation_deg", "sun_azimuth_deg", "sun_scale", "sky_scale",
            "sky")  # fmt: skip
    label = t.get("label", string)
    by_sun = t.has("sun_elevation_deg") or t.has("sun_azimuth_deg")
    if by_sun == t.has("time"):
        t.fail("give exactly one of time or sun_elevation_deg + sun_azimuth_deg", "time")
    when = _time_of_sun(t, site, capture) if by_sun else _state_time(t, site, capture)
    sp = sun_position(site, when)
    if not sp.above_horizon:
        t.fail(f"the sun is below the horizon then (elevation {sp.elevation_deg:.2f}°)", "time")
    sky = t.get("sky", raw, None)
    if sky is not None and not isinstance(sky, dict):
        t.fail("expected a table (the keys of [capture.truth])", "sky")
    st = EvaluateState(label, when, t.get("sun_scale", number, 1.0, lo=0.0),
                       t.get("sky_scale", number, 1.0, lo=0.0, lo_open=True), sky)  # fmt: skip
    t.finish()
    return st


def _evaluate(t: Table, site: Site, capture: Capture) -> tuple[EvaluateState, ...]:
    t.allow("states")
    states = tuple(_evaluate_state(s, site, capture) for s in list_of_tables(t, "states", True))
    labels = [s.label for s in states]
    if len(set(labels)) != len(labels):
        t.fail(f"duplicate labels {sorted({x for x in labels if labels.count(x) > 1})}", "states")
    t.finish()
    return states


# --------------------------------------------------------------------------- meshes


def _mesh_from_file(path: Path) -> TriangleMesh:
    """The mesh of ``path`` with trimesh's area-weighted vertex normals. A vertex that only
    zero-area faces use has no normal (trimesh gives 0): it gets +Y — such faces cover no pixel
    and no ray hits them, so any unit normal renders the same — and a warning gives the count."""

    m = load_mesh(path)
    uv = getattr(m.visual, "uv", None)
    uv = None if uv is None or len(uv) != len(m.vertices) else np.asarray(uv, dtype=np.float64)
    n = np.array(m.vertex_normals, dtype=np.float64)
    lone = ~(np.linalg.norm(n, axis=1) > 0)
    if lone.any():
        n[lone] = (0.0, 1.0, 0.0)
        log.warning(
            "%s: %d vertices only on zero-area faces; their normal set to +Y", path, lone.sum()
        )
    return TriangleMesh(
        np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int64), uv, n
    )


def surface_mesh(surface: Surface) -> TriangleMesh:
    """World-space mesh of a real surface (primitive or mesh file, then its pose)."""
    tex = surface.albedo_truth.texture_size_m if surface.albedo_truth else (1.0, 1.0)
    if surface.primitive is not None:
        m = surface.primitive.mesh(tex)
    else:
        m = _mesh_from_file(surface.mesh_file)
    return m.transformed(surface.pose.matrix())


def probe_grid_coverage(scene: Scene) -> dict[str, dict]:
    """Which vertices of each virtual object's posed mesh lie outside the probe grid:
    ``{name: {"vertices": count, "max_distance_m": farthest}}``. Their ambient is read at the
    grid's nearest face (clamped, :func:`ibl_dr.lighting.volume.trilinear_weights`) — a documented
    fallback, harmless while the distance is small against the spacing (the embedded scenes:
    the bottom 5 cm below a grid that starts 5 cm above the ground). An object with every vertex
    outside raises :class:`SceneError` naming ``[probes]``: its ambient would come from probes
    that are not where it is. ``{}`` for a scene without ``[probes]``."""
    if scene.probes is None:
        return {}
    lo = np.asarray(scene.probes.min_m)
    hi = scene.probes.grid_max_m()
    out = {}
    for obj in scene.virtual_objects:
        v = virtual_mesh(obj).vertices
        dist = np.maximum(np.maximum(lo - v, v - hi), 0.0).max(axis=1)
        outside = dist > 1e-9
        if outside.all():
            vlo, vhi = v.min(axis=0).round(3).tolist(), v.max(axis=0).round(3).tolist()
            raise SceneError(
                f"{scene.file}: [probes] grid {np.round(lo, 3).tolist()}–"
                f"{np.round(hi, 3).tolist()} m does not reach virtual object {obj.name!r} "
                f"(its mesh spans {vlo}–{vhi} m)"
            )
        far = float(dist.max())
        out[obj.name] = {"vertices": int(outside.sum()), "max_distance_m": round(far, 6)}
    return out


def virtual_mesh(obj: VirtualObject) -> TriangleMesh:
    """World-space mesh of a virtual object. ``anchor = "base"`` puts the bottom centre of the
    posed mesh's bounding box at ``translation_m``; ``"origin"`` puts the mesh origin there."""
    m = _mesh_from_file(obj.mesh_file)
    pose = obj.pose.matrix()
    if obj.anchor == "base":
        p = m.vertices @ pose[:3, :3].T
        lo, hi = p.min(axis=0), p.max(axis=0)
        pose[:3, 3] -= np.array([(lo[0] + hi[0]) / 2, lo[1], (lo[2] + hi[2]) / 2])
    return m.transformed(pose)
