"""Shared test scenes: an open plane (a 4 km quad, so nearly infinite) seen from 1.5 m."""

from pathlib import Path

import numpy as np

from ibl_dr.io import write_exr
from ibl_dr.scene import load_scene

OPEN_GROUND = """\
name = "open"
[site]
latitude_deg = 57.05
longitude_deg = 9.92
timezone = "Europe/Copenhagen"
[capture]
file = "cap.exr"
position_m = [0.0, 1.5, 0.0]
time = "2026-06-21T14:00:00"
[camera]
resolution = [32, 24]
vfov_deg = 60.0
look_at = { eye_m = [2.0, 1.6, 2.0], target_m = [0.0, 0.3, 0.0] }
[[surfaces]]
name = "ground"
primitive = { type = "quad", center_m = [0.0, 0.0, 0.0], size_m = [4000.0, 4000.0] }
albedo_truth = { value = [0.3, 0.3, 0.3] }
[probes]
min_m = [-1.0, 0.1, -1.0]
max_m = [1.0, 1.1, 1.0]
spacing_m = 0.5
"""


def open_ground(tmp_path: Path, extra: str = "", shape=(32, 64)):
    """The open-ground scene (plus the TOML tables ``extra``) with a constant capture of
    ``shape``, written to ``tmp_path`` and loaded."""
    write_exr(tmp_path / "cap.exr", np.ones((*shape, 3), np.float32))
    (tmp_path / "scene.toml").write_text(OPEN_GROUND + extra)
    return load_scene(tmp_path)
