"""``ibl-dr init DIR --capture HDRI --model MESH ... --site LAT,LON --time ISO8601``: a scene
folder from a user's own files (docs/OWN_DATA.md).

Copies the capture and the meshes into ``DIR`` (``models/``), one ``[[surfaces]]`` entry per mesh
part (a glTF node's primitive, an OBJ group: trimesh's scene geometry; each written as its own
``.glb`` when a file holds several), diffuse and casting shadows; the capture's heading
``north_deg = "sun"`` when it shows a sun, its working size 512 × 256 unless given. Writes
``scene.toml`` (validated by :func:`ibl_dr.scene.spec.load_scene` before the folder appears:
nothing half-made is left), then prints what is still the user's to decide (camera pose, probe
box, the capture point and heading to check) and ``ibl-dr info``'s summary.
"""

from __future__ import annotations

import json
import re
import shutil
import tempfile
from pathlib import Path

import numpy as np
import trimesh

from ibl_dr.cli.info import scene_summary
from ibl_dr.core.envmap import resample_equirect
from ibl_dr.core.hdr import hdr_size, read_hdr_with_report
from ibl_dr.core.mesh_io import load_mesh
from ibl_dr.offline.capture_sun import detect_sun
from ibl_dr.offline.folder import mesh_dependencies
from ibl_dr.scene.spec import load_scene
from ibl_dr.scene.sun import Site, parse_time, sun_position

#: The working size a capture larger than it is resampled to (the embedded scenes' size).
DEFAULT_RESOLUTION = (512, 256)


def _floats(text: str, n: int, what: str) -> list[float]:
    try:
        v = [float(x) for x in text.split(",")]
    except ValueError:
        v = []
    if len(v) != n:
        raise ValueError(f"{what}: expected {n} comma-separated numbers, got {text!r}")
    return v


def _resolution(text: str | None, file_size: tuple[int, int]) -> list[int]:
    if text is None:
        W, H = file_size
        return list(DEFAULT_RESOLUTION) if W > DEFAULT_RESOLUTION[0] else [W, H]
    m = re.fullmatch(r"(\d+)[x×,](\d+)", text.strip())
    if not m or int(m.group(1)) != 2 * int(m.group(2)):
        raise ValueError(f"--resolution: expected WxH with W = 2·H (e.g. 512x256), got {text!r}")
    return [int(m.group(1)), int(m.group(2))]


def _name(text: str, taken: set[str]) -> str:
    base = re.sub(r"[^A-Za-z0-9_]+", "_", text).strip("_").lower() or "part"
    name, k = base, 2
    while name in taken:
        name, k = f"{base}_{k}", k + 1
    taken.add(name)
    return name


def _parts(path: Path) -> list[tuple[str, trimesh.Trimesh]]:
    """``(node name, mesh in the file's frame)`` per geometry node of a mesh file."""
    sc = trimesh.load(str(path), force="scene", process=False)
    out = []
    for node in sc.graph.nodes_geometry:
        T, geom = sc.graph[node]
        m = sc.geometry[geom]
        if isinstance(m, trimesh.Trimesh) and len(m.faces):
            m = m.copy()
            m.apply_transform(T)
            out.append((str(node), m))
    return out


def _copy_model(src: Path, models: Path, taken: set[str]) -> list[tuple[str, str]]:
    """Copy one model into ``models/``: ``[(surface name, path relative to the scene)]``, one
    per part; a single-part file is copied as it is (with the buffers it loads)."""
    load_mesh(src)  # a clear error for a missing, unreadable or empty mesh
    parts = _parts(src)
    if len(parts) <= 1:
        for dep in [src, *mesh_dependencies(src)]:
            target = models / dep.resolve().relative_to(src.resolve().parent)
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(dep, target)
        return [(_name(src.stem, taken), f"models/{src.name}")]
    out = []
    for node, m in parts:
        name = _name(f"{src.stem}_{node}", taken)
        m.export(models / f"{name}.glb", file_type="glb")
        out.append((name, f"models/{name}.glb"))
    return out


def _toml(v) -> str:
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_toml(x)}" for k, x in v.items()) + " }"
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml(x) for x in v) + "]"
    return repr(float(v)) if isinstance(v, float) else str(v)


def _section(header: str, values: dict) -> str:
    return f"{header}\n" + "".join(f"{k} = {_toml(v)}\n" for k, v in values.items()) + "\n"


def _probe_box(obj_bounds: np.ndarray) -> dict:
    """A probe box around the virtual objects (0.5 m margin, 5 cm above their base, as the
    embedded scenes' grids) with 0.25 m spacing."""
    lo, hi = obj_bounds
    lo = np.array([lo[0] - 0.5, lo[1] + 0.05, lo[2] - 0.5])
    hi = np.array([hi[0] + 0.5, hi[1] + 0.5, hi[2] + 0.5])
    return {"min_m": lo.round(3).tolist(), "max_m": hi.round(3).tolist(), "spacing_m": 0.25}


def _north(capture: Path, resolution) -> tuple[float | str, str]:
    """``"sun"`` when the capture shows a sun, else 0 (with the reason)."""
    L, _, _ = read_hdr_with_report(capture, negative="repair")
    if (L.shape[1], L.shape[0]) != tuple(resolution):
        L = resample_equirect(L, resolution)
    det = detect_sun(L, name=str(capture))
    if det.sun_visible:
        return "sun", "fitted from the capture's sun against the solar model (offline.json)"
    return 0.0, f"0: no sun visible in the capture ({det.reason}); set capture.north_deg"


def _check_daylight(site: Site, when, text: str) -> None:
    sp = sun_position(site, when)
    if not sp.above_horizon:
        raise ValueError(
            f"--time {text}: the sun is {sp.elevation_deg:.1f}° below the horizon at "
            f"{site.latitude_deg:g}, {site.longitude_deg:g} ({site.timezone}); the offline maps "
            "need a daylight capture: check --time and --timezone"
        )


def ground_point(model: trimesh.Trimesh, x: float, z: float) -> np.ndarray:
    """``(x, y, z)`` on the lowest upward-facing surface of ``model`` under ``(x, z)`` (the
    ground, not a roof or the underside of a ground slab); its lowest point without one. A
    vertical ray against every triangle (barycentric test in plan)."""
    t = np.asarray(model.triangles, np.float64)
    a, b, c = t[:, 0], t[:, 1], t[:, 2]
    d1, d2 = b - a, c - a
    det = d1[:, 0] * d2[:, 2] - d2[:, 0] * d1[:, 2]
    px, pz = x - a[:, 0], z - a[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = (px * d2[:, 2] - d2[:, 0] * pz) / det
        v = (d1[:, 0] * pz - px * d1[:, 2]) / det
    inside = (det != 0) & (u >= 0) & (v >= 0) & (u + v <= 1)
    up = inside & (np.asarray(model.face_normals)[:, 1] > 0.5)
    y = a[:, 1] + u * d1[:, 1] + v * d2[:, 1]
    ground = float(y[up].min()) if up.any() else float(model.bounds[0][1])
    return np.array([x, round(ground, 3), z])


def _object_entry(src: Path, models: Path, ground: np.ndarray, taken: set[str]):
    """A virtual object stood on the ground under the capture point (``anchor = "base"``):
    ``(its [[virtual_objects]] values, its bounds there (2, 3), the point)``."""
    shutil.copy2(src, models / src.name)
    centre = [round(float(c), 3) for c in ground]
    ob = load_mesh(src).bounds
    size = ob[1] - ob[0]
    lo = np.array(centre) - [size[0] / 2, 0, size[2] / 2]
    entry = {"name": _name(src.stem, taken), "mesh": f"models/{src.name}", "anchor": "base",
             "pose": {"translation_m": centre}}  # fmt: skip
    return entry, np.array([lo, lo + size]), centre


def _site(args) -> Site:
    lat, lon = _floats(args.site, 2, "--site")
    return Site(latitude_deg=lat, longitude_deg=lon, timezone=args.timezone)


def _capture_section(args, capture: Path, model: trimesh.Trimesh, notes: list[str]):
    """``[capture]``'s values and the ground point under the capture; the capture point and
    heading guessed when not given (noted)."""
    W, H = hdr_size(capture)
    if W != 2 * H:
        raise ValueError(f"{capture}: {W}×{H} is not a 2:1 equirect map")
    res = _resolution(args.resolution, (W, H))
    if args.position is None:
        c = model.bounds.mean(axis=0)
        ground = ground_point(model, c[0], c[2])
        pos = [float(ground[0]), float(ground[1] + 1.5), float(ground[2])]
        notes.append(
            f"capture.position_m = {np.round(pos, 3).tolist()}: 1.5 m above the ground at the "
            "model's plan centre — set it to where the capture was taken"
        )
    else:
        pos = _floats(args.position, 3, "--position")
        ground = ground_point(model, pos[0], pos[2])
    if args.north is None:
        north, why = _north(capture, res)
    else:
        north, why = (args.north if args.north == "sun" else float(args.north)), "given"
    notes.append(f"capture.north_deg = {_toml(north)}: {why}")
    return ground, {
        "file": f"capture{capture.suffix.lower()}",
        "position_m": [round(float(x), 3) for x in pos],
        "time": args.time,
        "resolution": res,
        "north_deg": north,
    }


def _objects_text(args, models: Path, ground: np.ndarray, notes: list[str]) -> str:
    """The ``[[virtual_objects]]`` entries and, with any, a ``[probes]`` box around them."""
    text, boxes, taken = "", [], set()
    for o in args.object or []:
        entry, box, centre = _object_entry(Path(o), models, ground, taken)
        boxes.append(box)
        text += _section("[[virtual_objects]]", entry)
        notes.append(
            f"virtual object {entry['name']!r} stands on the ground under the capture point "
            f"{centre}: set its pose"
        )
    if boxes:
        b = np.array(boxes)
        text += _section("[probes]", _probe_box(np.array([b[:, 0].min(0), b[:, 1].max(0)])))
        notes.append("[probes]: a box 0.5 m around the virtual objects, 0.25 m apart: check it")
    return text


#: What init cannot know from the files.
ALWAYS_TO_DECIDE = (
    "[camera]: not set — add resolution, vfov_deg (or intrinsics) and the pose (world_from_camera "
    "or look_at) for estimate, render, evaluate and replay",
    "surfaces are diffuse and cast shadows; mark specular, glass or moving parts diffuse = false "
    "(docs/SCENES.md)",
)


def write_scene(folder: Path, args) -> list[str]:
    """Fill ``folder`` (empty) from ``args``; returns the notes of what is left to decide."""
    site = _site(args)
    _check_daylight(site, parse_time(args.time, site), args.time)
    capture = Path(args.capture)
    models = folder / "models"
    models.mkdir()
    taken: set[str] = set()
    surfaces = [p for m in args.model for p in _copy_model(Path(m), models, taken)]
    model = trimesh.util.concatenate([load_mesh(folder / rel) for _, rel in surfaces])
    notes: list[str] = []
    ground, cap = _capture_section(args, capture, model, notes)
    shutil.copy2(capture, folder / cap["file"])
    text = f"format = 1\nname = {_toml(folder.name)}\n"
    what = args.description or (f"Made by ibl-dr init from {capture.name} and "
                                f"{', '.join(Path(m).name for m in args.model)}.")  # fmt: skip
    text += f"description = {_toml(what)}\n\n"
    text += _section("[site]", {"latitude_deg": site.latitude_deg,
                                "longitude_deg": site.longitude_deg,
                                "timezone": site.timezone})  # fmt: skip
    text += _section("[capture]", cap)
    text += "".join(_section("[[surfaces]]", {"name": n, "mesh": rel}) for n, rel in surfaces)
    text += _objects_text(args, models, ground, notes)
    (folder / "scene.toml").write_text(text)
    return notes + list(ALWAYS_TO_DECIDE)


def command(args) -> int:
    """``ibl-dr init``: write the scene folder (module docstring); print the notes and the
    scene's ``ibl-dr info`` summary (``--json``: one object)."""
    dest = Path(args.dir)
    if dest.exists() and (not dest.is_dir() or any(dest.iterdir())):
        raise ValueError(f"{dest}: exists and is not an empty folder (init writes a new scene)")
    dest.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=dest.parent, prefix=f".{dest.name}.") as tmp:
        work = Path(tmp) / dest.name
        work.mkdir()
        try:
            notes = write_scene(work, args)
            load_scene(work / "scene.toml")  # validated before it appears
        except ValueError as e:  # name the folder the user asked for, not the temporary one
            raise type(e)(str(e).replace(str(work), str(dest))) from e
        if dest.exists():
            dest.rmdir()
        work.rename(dest)
    scene = load_scene(dest / "scene.toml")
    summary = scene_summary(scene)
    if args.json:
        print(json.dumps({"scene": str(dest / "scene.toml"), "to_decide": notes,
                          "info": summary}, indent=2))  # fmt: skip
        return 0
    print(f"wrote {dest / 'scene.toml'}; still yours to decide:")
    print("".join(f"  - {n}\n" for n in notes), end="")
    print(json.dumps(summary, indent=2))
    return 0
