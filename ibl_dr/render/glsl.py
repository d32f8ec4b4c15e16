"""The renderer's GLSL sources, read from the package data ``ibl_dr/render/shaders/*.glsl``.

The one piece of templating is explicit and line-based: a line ``#include "NAME.glsl"`` is
replaced by that file's text (itself expanded; a file may include another once per use), so the
shared pieces — the probes' irradiance lookup (``probe_irradiance.glsl``) and the shadow-map
test (``shadow_map.glsl``) — are written once. Nothing else is substituted: every ``#define``,
constant and uniform is in the files as read. GLSL 3.30 core (OpenGL 3.3).
"""

from __future__ import annotations

import functools
import re
from importlib import resources

#: The shader files' folder inside this package (package data, see pyproject.toml).
SHADER_DIR = "shaders"
#: An include line: ``#include "NAME.glsl"`` alone on its line.
INCLUDE = re.compile(r'^#include "([A-Za-z0-9_.]+\.glsl)"\n', flags=re.M)


def shader_names() -> list[str]:
    """The ``.glsl`` files shipped with the renderer, sorted."""
    folder = resources.files(__package__) / SHADER_DIR
    return sorted(p.name for p in folder.iterdir() if p.name.endswith(".glsl"))


@functools.cache
def shader_source(name: str) -> str:
    """The text of shader file ``name`` (e.g. ``"object.frag.glsl"``) with its includes
    expanded. Raises ``FileNotFoundError`` for a file that is not shipped."""
    return _expand(name, ())


def _expand(name: str, stack: tuple[str, ...]) -> str:
    if name in stack:
        raise ValueError(f"GLSL include cycle: {' → '.join((*stack, name))}")
    path = resources.files(__package__) / SHADER_DIR / name
    if not path.is_file():
        raise FileNotFoundError(f"no shader {name!r} in ibl_dr.render/{SHADER_DIR}")
    text = path.read_text(encoding="utf-8")
    return INCLUDE.sub(lambda m: _expand(m.group(1), (*stack, name)), text)
