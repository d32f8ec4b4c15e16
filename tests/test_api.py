"""The public API (``ibl_dr.__all__``) resolves, and docs/API.md's example runs as written."""

from __future__ import annotations

import os
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

import ibl_dr
from ibl_dr.evaluate.frames import true_lighting

ROOT = Path(__file__).resolve().parents[1]


def test_every_public_name_resolves_to_its_stage():
    for name in ibl_dr.__all__:
        assert getattr(ibl_dr, name) is not None, name
    with pytest.raises(AttributeError, match="no_such_name"):
        ibl_dr.no_such_name  # noqa: B018


def _example() -> str:
    text = (ROOT / "docs" / "API.md").read_text()
    (block,) = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    return block


@pytest.mark.mitsuba
@pytest.mark.gl
def test_the_api_example_runs_as_written(tmp_path, offline_quick_parking, capsys):
    """The example from a fresh working folder holding the scenes; its offline folder is the
    session's quick parking maps (``ensure_offline`` must accept them as current)."""
    (tmp_path / "scenes").symlink_to(ROOT / "scenes", target_is_directory=True)
    shutil.copytree(offline_quick_parking, tmp_path / "out" / "offline" / "parking")
    before = os.getcwd()
    os.chdir(tmp_path)
    try:
        env: dict = {}
        exec(compile(_example(), "docs/API.md", "exec"), env)
    finally:
        os.chdir(before)
    out = capsys.readouterr().out
    assert "Pa" in out and "object ΔE2000" in out
    e, truth = env["e"], true_lighting(env["state"])
    # in-model frame, 1 % of noise-free Monte Carlo: the estimate's own 2-sigma band (plus the
    # frame's path-tracing noise at 128 spp, under 1 %) holds the true Pa, Pd
    for k in ("Pa", "Pd"):
        est, sig = getattr(e, k), getattr(e, k + "_sigma")
        assert np.all(np.abs(est - truth[k]) <= 2 * sig + 0.01 * truth[k]), (k, est, truth[k])
    assert env["augmented"].hdr.shape == env["frame"].shape
    # a 2-pass reference at 64 spp is noise-limited: its two halves differ by the floor; the
    # real-time render's own error against converged references is under 1 ΔE2000 (results/)
    s = env["score"]
    assert s.metrics["object"]["pixels"] > 0
    assert s.metrics["object"]["delta_e2000_mean"] <= s.noise_floor["object"] + 1.0
