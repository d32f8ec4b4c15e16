"""A user's scene.toml beyond the embedded scenes: optional [camera] and [probes],
[[evaluate.states]] (and the default states for any site), and ``ibl-dr init``'s refusals — each
a one-line error naming the file and key, or the argument (docs/OWN_DATA.md)."""

import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

from ibl_dr.cli.main import main
from ibl_dr.core.hdr import write_rgbe
from ibl_dr.evaluate.states import states_of
from ibl_dr.perframe.estimator import FrameEstimator
from ibl_dr.scene.spec import SceneError, load_scene
from ibl_dr.scene.sun import sun_position

ROOT = Path(__file__).resolve().parents[1]


def _copy(tmp_path: Path, edit) -> Path:
    d = tmp_path / "s"
    shutil.copytree(ROOT / "scenes" / "courtyard", d)
    (d / "scene.toml").write_text(edit((d / "scene.toml").read_text()))
    return d


def _drop(text: str, section: str) -> str:
    """``text`` without the ``[section]`` table (up to the next header)."""
    return re.sub(rf"\n\[{section}\]\n(?:(?!\n\[).)*", "\n", text, flags=re.S)


def test_camera_and_probes_are_optional_until_a_step_needs_them(tmp_path):
    d = _copy(tmp_path, lambda t: _drop(_drop(t, "camera"), "probes"))
    s = load_scene(d)
    assert s.camera is None and s.probes is None
    with pytest.raises(SceneError, match=r"scene\.toml: \[camera\]: missing; the per-frame est"):
        FrameEstimator(s, tmp_path / "none")
    rc = main(["info", str(d)])
    assert rc == 0


STATES = """
[[evaluate.states]]
label = "early"
time = "09:30"

[[evaluate.states]]
label = "hazy"
time = "2026-06-22T14:00:00"
sun_scale = 0.5
sky_scale = 1.2
"""


def test_evaluate_states_from_the_scene_and_a_default_set_for_any_scene(tmp_path):
    d = _copy(tmp_path, lambda t: t + STATES)
    st = states_of(load_scene(d))
    assert [(s.label, s.clock, s.day, s.sun_scale) for s in st] == [
        ("early", "09:30", "2026-06-21", 1.0), ("hazy", "14:00", "2026-06-22", 0.5)]  # fmt: skip
    renamed = _copy(tmp_path / "b", lambda t: t.replace('name = "courtyard"', 'name = "mine"'))
    labels = [s.label for s in states_of(load_scene(renamed))]
    assert labels == ["morning", "noon", "afternoon", "cloud"]
    by_sun = (
        STATES
        + '\n[[evaluate.states]]\nlabel = "sun"\nsun_elevation_deg = {el}\nsun_azimuth_deg = {az}\n'
    )
    sp = sun_position(load_scene(d).site, "2026-06-21T15:00:00")
    d2 = _copy(tmp_path / "e", lambda t: t + by_sun.format(el=sp.elevation_deg, az=sp.azimuth_deg))
    assert states_of(load_scene(d2))[2].clock == "15:00"  # the minute the sun stands there
    d3 = _copy(tmp_path / "f", lambda t: t + by_sun.format(el=80.0, az=180.0))
    with pytest.raises(SceneError, match=r"states\[2\]\.sun_elevation_deg: the sun does not come"):
        load_scene(d3)
    night = _copy(tmp_path / "c", lambda t: t + STATES.replace("09:30", "23:50"))
    with pytest.raises(SceneError, match=r"evaluate\.states\[0\]\.time: the sun is below"):
        load_scene(night)
    no_truth = _copy(tmp_path / "d", lambda t: re.sub(r"\nalbedo_truth = [^\n]*", "", t))
    with pytest.raises(ValueError, match=r"have no albedo_truth"):
        states_of(load_scene(no_truth))


def test_init_refuses_bad_inputs_in_one_line(tmp_path, capsys):
    cap = tmp_path / "c.hdr"
    write_rgbe(cap, np.ones((64, 128, 3), np.float32))
    base = ["init", str(tmp_path / "new"), "--capture", str(cap), "--model",
            str(ROOT / "scenes/plaza/models/bunny.glb"), "--site", "57.0,9.9"]  # fmt: skip
    cases = [
        (["--time", "2026-03-20T23:00:00"], r"sun is .* below the horizon"),
        (["--time", "2026-03-20T12:00:00", "--resolution", "300x100"], r"--resolution: expected"),
        (["--time", "noon"], r"time"),
    ]
    for extra, pattern in cases:
        assert main(base + extra) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and re.search(pattern, err), err
    write_rgbe(cap, np.ones((64, 100, 3), np.float32))
    assert main([*base, "--time", "2026-03-20T12:00:00"]) == 2
    assert "is not a 2:1 equirect map" in capsys.readouterr().err
    assert not (tmp_path / "new").exists()  # nothing half-made
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "x").write_text("")
    base[1] = str(tmp_path / "full")
    assert main([*base, "--time", "2026-03-20T12:00:00"]) == 2
    assert "not an empty folder" in capsys.readouterr().err


def test_files_outside_the_folder_are_allowed_and_reported(tmp_path, capsys):
    other = ROOT / "scenes" / "plaza" / "models" / "bunny.glb"
    d = _copy(tmp_path, lambda t: t.replace('mesh = "models/bunny.glb"', f'mesh = "{other}"'))
    assert main(["info", str(d)]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["files_outside_folder"] == [str(other.resolve())]


def test_a_surface_without_uvs_needs_the_unwrapper(tmp_path, monkeypatch):
    import sys

    from ibl_dr.offline.uv_albedo import uv_mesh

    s = load_scene(ROOT / "scenes" / "courtyard")
    monkeypatch.setitem(sys.modules, "xatlas", None)  # import fails as if not installed
    with pytest.raises(SceneError, match=r"has no UVs in \[0, 1\] and the unwrapper xatlas is not"):
        uv_mesh(s, s.surfaces[0])


def test_init_guesses_the_capture_point_on_the_ground_and_says_so(tmp_path, capsys):
    """Without ``--position`` the capture point is 1.5 m above the ground (the lowest
    upward-facing surface at the model's plan centre: the slab's top, not its underside) and
    the object stands there; a capture without a sun gets ``north_deg = 0``, noted."""
    import tomllib

    import trimesh

    slab = trimesh.creation.box((20.0, 0.2, 20.0))
    slab.apply_translation((0.0, -0.1, 0.0))
    slab.export(str(tmp_path / "slab.glb"))
    cap = tmp_path / "overcast.hdr"
    write_rgbe(cap, np.full((128, 256, 3), 0.4, np.float32))
    rc = main(["init", str(tmp_path / "p"), "--capture", str(cap), "--model",
               str(tmp_path / "slab.glb"), "--site", "57.0,9.9", "--time", "2026-03-20T12:00:00",
               "--object", str(ROOT / "scenes/plaza/models/bunny.glb"), "--json"])  # fmt: skip
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    spec = tomllib.loads((tmp_path / "p" / "scene.toml").read_text())
    assert spec["capture"]["position_m"] == [0.0, 1.5, 0.0]
    assert spec["capture"]["north_deg"] == 0.0 and spec["capture"]["resolution"] == [256, 128]
    assert spec["virtual_objects"][0]["pose"]["translation_m"] == [0.0, 0.0, 0.0]
    assert "albedo" not in spec["virtual_objects"][0]  # the mesh's own material
    assert any("no sun visible" in n for n in out["to_decide"])
    assert spec["probes"]["min_m"][1] == 0.05
