"""The inspection commands: ``ibl-dr info SCENE`` (validate a scene and summarise it as JSON),
``solar`` (the sun's position for a site and time: NREL SPA, Reda & Andreas 2004) and
``sun HDRI`` (the sun detected in an HDR equirect capture)."""

from __future__ import annotations

import json

from ibl_dr.core.hdr import hdr_size
from ibl_dr.core.mesh_io import load_mesh, mesh_report
from ibl_dr.offline.capture_sun import sun_command
from ibl_dr.offline.folder import scene_files
from ibl_dr.scene.spec import Scene, load_scene, probe_grid_coverage
from ibl_dr.scene.sun import Site, SunPosition, sun_position


def info(args) -> int:
    """``ibl-dr info SCENE``: the scene validated (its capture's size included) and summarised."""
    print(json.dumps(scene_summary(load_scene(args.scene)), indent=2))
    return 0


def scene_summary(s: Scene) -> dict:
    """``ibl-dr info``'s JSON of a loaded scene (its capture's header read and checked)."""
    sp = sun_position(s.site, s.capture.time)
    W, H = hdr_size(s.capture.file)
    if W != 2 * H:
        raise ValueError(f"{s.capture.file}: {W}×{H} is not a 2:1 equirect map")
    cap = {"width": W, "height": H, "working_size": list(s.capture.resolution or (W, H))}
    out = _scene_summary(s, sp, cap)
    out["files_outside_folder"] = files_outside(s)
    for v, n_out in zip(out["virtual_objects"], probe_grid_coverage(s).values(), strict=False):
        v["vertices_outside_probe_grid"] = n_out  # their ambient is clamped to the grid
    return out


def files_outside(s: Scene) -> list[str]:
    """The files ``s`` names (and its meshes load) that lie outside its folder (allowed),
    resolved (:func:`~ibl_dr.offline.folder.scene_files`)."""
    root = s.root.resolve()
    return [str(p) for p in scene_files(s) if not p.resolve().is_relative_to(root)]


def _scene_summary(s: Scene, sp: SunPosition, cap: dict) -> dict:
    """``info``'s JSON: site, capture (``cap``: its EXR header) with the sun ``sp`` then, camera,
    surfaces, virtual objects and the probe grid."""
    return {
        "name": s.name,
        "file": str(s.file),
        "site": {
            "latitude_deg": s.site.latitude_deg,
            "longitude_deg": s.site.longitude_deg,
            "timezone": s.site.timezone,
        },
        "capture": {
            "file": str(s.capture.file),
            "width": cap["width"],
            "height": cap["height"],
            "working_size": cap["working_size"],
            "north_deg": "sun" if s.capture.north_deg is None else s.capture.north_deg,
            "time_utc": s.capture.time.isoformat(),
            "sun_elevation_deg": round(sp.elevation_deg, 3),
            "sun_azimuth_deg": round(sp.azimuth_deg, 3),
            "sun_above_horizon": sp.above_horizon,
        },
        "camera": None
        if s.camera is None
        else {"resolution": list(s.camera.resolution), "vfov_deg": round(s.camera.vfov_deg, 3)},
        "surfaces": [
            {
                "name": x.name,
                "diffuse": x.diffuse,
                "geometry": x.primitive.kind if x.primitive else str(x.mesh_file.name),
            }
            for x in s.surfaces
        ],
        "virtual_objects": [_mesh_summary(v.name, v.mesh_file) for v in s.virtual_objects],
        "probe_grid": list(s.probes.grid_shape()) if s.probes is not None else None,
    }


def _mesh_summary(name: str, path) -> dict:
    """A virtual object's mesh as loaded (``load_mesh`` refuses a missing, empty or all-degenerate
    one by name): counts, degenerate/duplicate faces (the renderer drops them), watertightness
    (a caster that is not closed casts through a shadow map, not a shadow volume)."""
    r = mesh_report(load_mesh(path))
    return {
        "name": name,
        "mesh": str(path),
        "vertices": r.n_vertices,
        "faces": r.n_faces,
        "degenerate_faces": r.n_degenerate,
        "duplicate_faces": r.n_duplicate,
        "watertight": r.watertight,
        "shadows": "shadow volume" if r.watertight else "repair (trimesh), else a shadow map",
    }


def solar(args) -> int:
    """``ibl-dr solar``: the sun's position (true and apparent elevation, azimuth, direction)."""
    site = Site(latitude_deg=args.lat, longitude_deg=args.lon, timezone=args.timezone)
    sp = sun_position(site, args.time)
    out = {
        "time_utc": sp.time_utc.isoformat(),
        "elevation_deg": sp.elevation_deg,
        "apparent_elevation_deg": sp.apparent_elevation_deg,
        "azimuth_deg": sp.azimuth_deg,
        "above_horizon": sp.above_horizon,
        "direction": sp.direction.tolist() if sp.above_horizon else None,
    }
    print(json.dumps(out, indent=2))
    return 0


def sun(args) -> int:
    """``ibl-dr sun HDRI``: the sun detected in an HDR equirect capture."""
    return sun_command(args.hdri, args.json)
