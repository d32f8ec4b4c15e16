"""ibl_dr — image-based lighting of virtual objects in real outdoor scenes whose lighting keeps
changing, after the real-time outdoor AR pipeline of Jensen, Andersen and Madsen (2006), with
Mitsuba 3 / Dr.Jit for inverse rendering and references and OpenGL for real time.

Importing the package prepares the environment before ``drjit`` or ``OpenGL`` load (libLLVM
path, EGL when headless): see :mod:`ibl_dr.core.backend`. The public API below is loaded on
first use (``ibl_dr.load_scene`` imports only the scene stage); docs/API.md shows it end to end,
docs/ARCHITECTURE.md where each stage lives.
"""

from importlib import import_module

from ibl_dr.core import backend as _backend

_backend.bootstrap()

__version__ = "0.3.0"

#: Public name → the module that defines it, by pipeline stage.
_API = {
    "load_scene": "ibl_dr.scene.spec",
    "Scene": "ibl_dr.scene.spec",
    "SceneError": "ibl_dr.scene.spec",
    "sun_position": "ibl_dr.scene.sun",
    "run_offline": "ibl_dr.cli.offline",
    "ensure_offline": "ibl_dr.cli.offline",
    "read_offline": "ibl_dr.offline.folder",
    "read_frame": "ibl_dr.perframe.frame_io",
    "FrameEstimator": "ibl_dr.perframe.estimator",
    "TemporalFilter": "ibl_dr.perframe.temporal",
    "Augmenter": "ibl_dr.augment.augmenter",
    "AugmentOptions": "ibl_dr.augment.augmenter",
    "SkyState": "ibl_dr.evaluate.frames",
    "render_frame": "ibl_dr.evaluate.frames",
    "cached_reference": "ibl_dr.evaluate.references",
    "regions_of": "ibl_dr.evaluate.metrics",
    "score_frame": "ibl_dr.evaluate.score",
    "run_evaluate": "ibl_dr.cli.evaluate",
    "replay": "ibl_dr.sequence.replay",
    "ReplayOptions": "ibl_dr.sequence.replay",
}

__all__ = ["__version__", *_API]


def __getattr__(name: str):
    if name not in _API:
        raise AttributeError(f"module 'ibl_dr' has no attribute {name!r}")
    value = getattr(import_module(_API[name]), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_API))
