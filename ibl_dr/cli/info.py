"""The inspection commands: ``ibl-dr info SCENE`` (validate a scene and summarise it as JSON),
``solar`` (the sun's position for a site and time: NREL SPA, Reda & Andreas 2004) and
``sun HDRI`` (the sun detected in an HDR equirect capture)."""

from __future__ import annotations

import json

from ibl_dr.core.exr import exr_info
from ibl_dr.core.mesh_io import load_mesh, mesh_report
from ibl_dr.offline.capture_sun import sun_command
from ibl_dr.scene.spec import Scene, load_scene, probe_grid_coverage
from ibl_dr.scene.sun import Site, SunPosition, sun_position


def info(args) -> int:
    """``ibl-dr info SCENE``: the scene validated (its capture's size included) and summarised."""
    s = load_scene(args.scene)
    sp = sun_position(s.site, s.capture.time)
    cap = exr_info(s.capture.file)
    out = _scene_summary(s, sp, cap)
    for v, n_out in zip(out["virtual_objects"], probe_grid_coverage(s).values(), strict=True):
        v["vertices_outside_probe_grid"] = n_out  # their ambient is clamped to the grid
    if s.capture.resolution and tuple(s.capture.resolution) != (cap["width"], cap["height"]):
        raise ValueError(
            f"{s.file}: capture.resolution {list(s.capture.resolution)} does not "
            f"match {s.capture.file.name} ({cap['width']}×{cap['height']})"
        )
    print(json.dumps(out, indent=2))
    return 0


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
            "time_utc": s.capture.time.isoformat(),
            "sun_elevation_deg": round(sp.elevation_deg, 3),
            "sun_azimuth_deg": round(sp.azimuth_deg, 3),
            "sun_above_horizon": sp.above_horizon,
        },
        "camera": {
            "resolution": list(s.camera.resolution),
            "vfov_deg": round(s.camera.vfov_deg, 3),
        },
        "surfaces": [
            {
                "name": x.name,
                "diffuse": x.diffuse,
                "geometry": x.primitive.kind if x.primitive else str(x.mesh_file.name),
            }
            for x in s.surfaces
        ],
        "virtual_objects": [_mesh_summary(v.name, v.mesh_file) for v in s.virtual_objects],
        "probe_grid": list(s.probes.grid_shape()),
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
