"""Where ibl_dr keeps what it writes by default: the offline maps of a scene and the caches.

The cache (synthetic frames, path-traced references, benchmark maps) is ``$IBL_DR_CACHE`` when
set, else the user's cache directory (XDG base directory convention, via ``platformdirs``:
``~/.cache/ibl_dr`` on Linux); never inside the installed package.
"""

from __future__ import annotations

import os
from pathlib import Path

#: Environment variable naming the cache folder.
CACHE_ENV = "IBL_DR_CACHE"
#: Root of the default output folders, relative to the working directory.
RESULTS = Path("results")


def cache_dir(*parts: str) -> Path:
    """The cache folder ``$IBL_DR_CACHE/<parts…>`` (not created)."""
    root = os.environ.get(CACHE_ENV)
    if not root:
        import platformdirs  # deferred: only the default needs it

        root = platformdirs.user_cache_dir("ibl_dr", appauthor=False)
    return Path(root).expanduser().joinpath(*parts)


def default_offline_dir(scene_name: str) -> Path:
    """``results/offline/<scene>``: where ``ibl-dr offline`` writes and the later stages read."""
    return RESULTS / "offline" / scene_name


def default_output_dir(command: str, *parts: str) -> Path:
    """``results/<command>/<parts…>``: a command's default output folder."""
    return RESULTS.joinpath(command, *parts)
