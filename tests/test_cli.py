"""The ``ibl-dr`` command line: real runs, one-line errors with exit status 2."""

import ast
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ibl_dr.core.exr import read_exr, write_exr
from ibl_dr.offline.capture import read_capture
from ibl_dr.scene.spec import SceneError, load_scene

ROOT = Path(__file__).resolve().parents[1]


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "ibl_dr.cli.main", *args],
        capture_output=True,
        text=True,
        timeout=600,
        cwd=ROOT,
    )


@pytest.mark.parametrize("name", ["courtyard", "parking", "plaza"])
def test_info_summarises_embedded_scenes(name):
    r = _cli("info", f"scenes/{name}")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["name"] == name and out["capture"]["width"] == 2 * out["capture"]["height"]
    assert out["capture"]["sun_above_horizon"]


def test_bad_scene_is_one_line_error_without_traceback(tmp_path):
    (tmp_path / "scene.toml").write_text('name = "x"\nsizee = 3\n')
    r = _cli("info", str(tmp_path))
    assert r.returncode == 2
    assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert "scene.toml" in r.stderr and "sizee" in r.stderr
    r = _cli("--debug", "info", str(tmp_path))
    assert r.returncode != 0 and "Traceback" in r.stderr


def test_every_subcommand_has_a_handler_function():
    """``COMMANDS`` names one ``module:function`` per subcommand, and that function exists (read
    from the module's source: importing the command modules would load Mitsuba and OpenGL)."""
    from ibl_dr.cli.main import COMMANDS, build_parser

    (sub,) = [a for a in build_parser()._actions if a.dest == "command"]
    assert list(sub.choices) == list(COMMANDS)
    for target in COMMANDS.values():
        module, _, name = target.partition(":")
        path = ROOT.joinpath(*module.split(".")).with_suffix(".py")
        defs = {n.name for n in ast.parse(path.read_text()).body if isinstance(n, ast.FunctionDef)}
        assert name in defs, f"{target}: no such function"


@pytest.mark.parametrize("argv", [["--help"], ["info", "scenes/courtyard"]])
def test_help_and_info_load_no_renderer(argv):
    """The command modules are imported only when their command runs: ``--help`` and ``info``
    load neither Mitsuba/Dr.Jit nor OpenGL nor numba."""
    code = (
        "import contextlib, io, sys\n"
        "from ibl_dr.cli.main import main\n"
        "with contextlib.redirect_stdout(io.StringIO()):\n"
        "    try:\n"
        f"        main({argv!r})\n"
        "    except SystemExit:\n"
        "        pass\n"
        "print(sorted({m.split('.')[0] for m in sys.modules}"
        " & {'mitsuba', 'drjit', 'OpenGL', 'numba'}))\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]"


def test_solar_reports_night_without_a_direction():
    r = _cli("solar", "--lat", "57.05", "--lon", "9.92", "--time", "2026-12-21T23:00:00+01:00")
    out = json.loads(r.stdout)
    assert r.returncode == 0 and out["above_horizon"] is False and out["direction"] is None
    assert out["elevation_deg"] < -40


def test_solar_day_direction_is_unit_and_up():
    r = _cli("solar", "--lat", "57.05", "--lon", "9.92", "--time", "2026-06-21T13:22:00+02:00")
    out = json.loads(r.stdout)
    d = np.array(out["direction"])
    assert abs(np.linalg.norm(d) - 1) < 1e-12 and d[1] > 0.8  # solar noon, midsummer: ~56° up
    assert abs(out["azimuth_deg"] - 180) < 3


def _scene_copy(tmp_path: Path, capture: np.ndarray) -> Path:
    text = (ROOT / "scenes" / "courtyard" / "scene.toml").read_text()
    src = ROOT / "scenes" / "courtyard"
    for sub in ("textures", "models"):
        (tmp_path / sub).symlink_to(src / sub)
    write_exr(tmp_path / "capture.exr", capture)
    (tmp_path / "scene.toml").write_text(text)
    return tmp_path


def test_capture_is_resampled_to_its_resolution_and_a_wrong_aspect_is_rejected(tmp_path):
    s = load_scene(_scene_copy(tmp_path, np.full((128, 256, 3), 0.5, np.float32)))
    cap = read_capture(s)  # capture.resolution [512, 256]: the file is resampled to it
    assert cap.L.shape == (256, 512, 3) and cap.file_size == (256, 128)
    np.testing.assert_allclose(cap.L, 0.5, rtol=1e-6)  # area averaging keeps a constant
    text = (tmp_path / "scene.toml").read_text().replace("resolution = [512, 256]\n", "", 1)
    (tmp_path / "scene.toml").write_text(text)
    write_exr(tmp_path / "capture.exr", np.ones((100, 300, 3), np.float32))
    with pytest.raises(SceneError, match="not a 2:1 equirect"):
        read_capture(load_scene(tmp_path))


def test_capture_with_nan_is_rejected_and_negatives_repaired(tmp_path):
    L = np.ones((256, 512, 3), np.float32)
    L[3, 4, 1] = -0.25
    s = load_scene(_scene_copy(tmp_path, L))
    cap = read_capture(s)
    assert cap.pixels.n_negative == 1 and cap.L.min() == 0.0
    L[5, 6, 0] = np.nan
    # write_exr refuses NaN, so write it through OpenEXR directly
    import OpenEXR

    hdr = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    chans = {c: np.ascontiguousarray(L[..., k]) for k, c in enumerate("RGB")}
    OpenEXR.File(hdr, chans).write(str(tmp_path / "capture.exr"))
    with pytest.raises(ValueError, match="NaN"):
        read_capture(load_scene(tmp_path))


@pytest.mark.mitsuba
def test_preview_job_writes_finite_maps(tmp_path):
    out = tmp_path / "prev"
    r = _cli("preview", "scenes/parking", "--out", str(out), "--spp", "4", "--quiet")
    assert r.returncode == 0, r.stderr
    summary = json.loads((out / "preview.json").read_text())
    assert summary["scene"] == "parking" and summary["camera_view"]["lighting"].startswith("sunsky")
    for name in ("envmap_normal.exr", "camera_normal.exr", "camera_view.exr"):
        img = read_exr(out / name, negative="keep")
        assert np.all(np.isfinite(img))
    view = read_exr(out / "camera_view.exr")
    assert view.shape == (480, 640, 3) and view.mean() > 0
    cov = summary["envmap_coverage"]
    assert abs(sum(cov.values()) - 1) < 1e-3 and 0.3 < cov["sky"] < 0.6
    assert (out / "contact_sheet.png").stat().st_size > 10_000
    assert not list(out.glob(".*.tmp"))
