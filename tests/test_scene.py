"""Scene loading: the embedded scenes load; every kind of bad input names file and key."""

from pathlib import Path

import numpy as np
import pytest

from ibl_dr.core.exr import write_exr
from ibl_dr.scene.spec import SceneError, _mesh_from_file, load_scene, surface_mesh, virtual_mesh

ROOT = Path(__file__).resolve().parents[1]
SCENES = ["courtyard", "parking"]

MINIMAL = """\
name = "t"
[site]
latitude_deg = 57.0
longitude_deg = 9.9
timezone = "Europe/Copenhagen"
[capture]
file = "cap.exr"
position_m = [0.0, 1.5, 0.0]
time = "2026-06-21T12:00:00"
[camera]
resolution = [64, 48]
vfov_deg = 50.0
look_at = { eye_m = [3.0, 1.6, 3.0], target_m = [0.0, 0.5, 0.0] }
[[surfaces]]
name = "ground"
primitive = { type = "quad", center_m = [0.0, 0.0, 0.0], size_m = [10.0, 10.0] }
albedo_truth = { value = [0.3, 0.3, 0.3] }
[[surfaces]]
name = "wall"
primitive = { type = "box", center_m = [0.0, 1.0, -3.0], size_m = [4.0, 2.0, 0.5] }
[probes]
min_m = [-1.0, 0.0, -1.0]
max_m = [1.0, 1.0, 1.0]
spacing_m = 0.5
"""


def _write(tmp_path: Path, text: str) -> Path:
    write_exr(tmp_path / "cap.exr", np.ones((8, 16, 3), np.float32))
    (tmp_path / "scene.toml").write_text(text)
    return tmp_path


@pytest.mark.parametrize("name", SCENES)
def test_embedded_scenes_load(name):
    s = load_scene(ROOT / "scenes" / name)
    assert s.name == name and s.capture.file.is_file()
    assert s.capture.time.tzinfo is not None
    assert any(x.diffuse for x in s.surfaces) and s.virtual_objects
    for surf in s.surfaces:
        m = surface_mesh(surf)
        assert m.n_faces > 0 and np.all(np.isfinite(m.vertices))
        if surf.albedo_truth is not None and surf.albedo_truth.texture is not None:
            assert m.uv is not None
    for v in s.virtual_objects:
        m = virtual_mesh(v)
        # anchor = "base": the object stands on the ground at its translation.
        assert abs(m.vertices[:, 1].min() - v.pose.translation_m[1]) < 1e-9


def test_minimal_scene_and_defaults(tmp_path):
    s = load_scene(_write(tmp_path, MINIMAL))
    assert s.site.altitude_m == 0.0 and s.surfaces[1].diffuse and s.surfaces[1].caster
    assert s.surfaces[1].albedo_truth is None
    # naive time is local (CEST, +02:00) → 10:00 UTC
    assert s.capture.time.hour == 10
    assert s.probes.grid_shape() == (5, 3, 5)
    np.testing.assert_allclose(s.camera.vfov_deg, 50.0)
    m = s.camera.world_from_camera
    np.testing.assert_allclose(m[:3, 3], [3.0, 1.6, 3.0])


BAD = [
    # (replace this, with this, message fragment that must appear)
    ('name = "t"\n', "", "name: missing required key"),
    ("vfov_deg = 50.0", "vfov = 50.0", "units are part of the name: vfov_deg"),
    ("vfov_deg = 50.0", "vfvo_deg = 50.0", "did you mean 'vfov_deg'"),
    ("spacing_m = 0.5", "spacing = 0.5", "probes.spacing"),
    ("size_m = [4.0, 2.0, 0.5]", "size_m = [4.0, 2.0]", "surfaces[1].primitive.size_m"),
    ("size_m = [4.0, 2.0, 0.5]", "size_m = [4.0, -2.0, 0.5]", "out of range"),
    ("latitude_deg = 57.0", "latitude_deg = 97.0", "site.latitude_deg"),
    ('timezone = "Europe/Copenhagen"', 'timezone = "Mars/Olympus"', "site.timezone"),
    ('file = "cap.exr"', 'file = "missing.exr"', "capture.file: file 'missing.exr' not found"),
    ('time = "2026-06-21T12:00:00"', 'time = "yesterday"', "capture.time"),
    ('type = "quad"', 'type = "sphere"', "not one of box, quad, cylinder"),
    ("max_m = [1.0, 1.0, 1.0]", "max_m = [1.0, -1.0, 1.0]", "probes.max_m"),
    ("vfov_deg = 50.0", "vfov_deg = 50.0\nintrinsics = { fx = 50.0, fy = 50.0 }", "exactly one"),
    (
        "albedo_truth = { value = [0.3, 0.3, 0.3] }",
        "albedo_truth = { value = [0.3, 1.3, 0.3] }",
        "albedo_truth.value",
    ),
    ('name = "wall"', 'name = "ground"', "duplicate surface names"),
    ("[probes]", "colour = 3\n[probes]", "unknown key"),
    ("resolution = [64, 48]", "resolution = [64, 0]", "camera.resolution"),
    ("position_m = [0.0, 1.5, 0.0]", 'position_m = "centre"', "capture.position_m"),
]


@pytest.mark.parametrize("old,new,fragment", BAD)
def test_bad_scene_files_name_file_and_key(tmp_path, old, new, fragment):
    assert old in MINIMAL
    folder = _write(tmp_path, MINIMAL.replace(old, new, 1))
    with pytest.raises(SceneError) as e:
        load_scene(folder)
    msg = str(e.value)
    assert str(folder / "scene.toml") in msg and fragment in msg, msg


def test_unit_less_length_key_gets_a_unit_hint(tmp_path):
    folder = _write(
        tmp_path, MINIMAL.replace("center_m = [0.0, 1.0, -3.0]", "center = [0.0, 1.0, -3.0]")
    )
    with pytest.raises(SceneError, match="center_m"):
        load_scene(folder)


def test_world_from_camera_must_be_rigid(tmp_path):
    text = MINIMAL.replace(
        "look_at = { eye_m = [3.0, 1.6, 3.0], target_m = [0.0, 0.5, 0.0] }",
        "world_from_camera = [[2.0, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]",
    )
    with pytest.raises(SceneError, match=r"camera\.world_from_camera.*rotation"):
        load_scene(_write(tmp_path, text))


def test_not_toml_and_missing_folder(tmp_path):
    with pytest.raises(SceneError, match="scene file not found"):
        load_scene(tmp_path / "nowhere")
    (tmp_path / "scene.toml").write_text("name = [unclosed")
    with pytest.raises(SceneError, match="not valid TOML"):
        load_scene(tmp_path)


def test_mesh_that_decodes_to_nothing_is_an_error(tmp_path):
    (tmp_path / "empty.obj").write_text("# nothing here\n")
    text = MINIMAL.replace(
        'primitive = { type = "box", center_m = [0.0, 1.0, -3.0], size_m = [4.0, 2.0, 0.5] }',
        'mesh = "empty.obj"',
    )
    s = load_scene(_write(tmp_path, text))
    with pytest.raises(ValueError, match=r"empty\.obj"):
        surface_mesh(s.surface("wall"))


def test_mesh_with_a_degenerate_face_loads_without_nan_or_numpy_warning(tmp_path, caplog):
    import warnings

    import trimesh

    ico = trimesh.creation.icosphere(1)
    v = np.vstack([ico.vertices, [[2.0, 2.0, 2.0], [3.0, 3.0, 3.0]]])
    f = np.vstack([ico.faces, [[len(v) - 2, len(v) - 1, len(v) - 1]]])  # zero area
    trimesh.Trimesh(v, f, process=False).export(tmp_path / "degenerate.ply")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # numpy's divide warning would raise here
        m = _mesh_from_file(tmp_path / "degenerate.ply").transformed(np.diag([2.0, 2, 2, 1]))
    assert np.isfinite(m.normals).all()
    np.testing.assert_allclose(np.linalg.norm(m.normals, axis=1), 1.0, rtol=1e-12)
    np.testing.assert_allclose(m.normals[-2:], [[0, 1, 0], [0, 1, 0]], atol=1e-12)
    assert "2 vertices only on zero-area faces" in caplog.text
