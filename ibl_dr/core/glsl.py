"""GLSL sources read from package data: ``<package>/shaders/*.glsl`` (the renderer's in
``ibl_dr.render``, the normal map's in ``ibl_dr.offline``, the shared world-space vertex shader
in ``ibl_dr.core``).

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


def shader_names(package: str) -> list[str]:
    """The ``.glsl`` files shipped in ``package`` (e.g. ``"ibl_dr.render"``), sorted."""
    folder = resources.files(package) / SHADER_DIR
    return sorted(p.name for p in folder.iterdir() if p.name.endswith(".glsl"))


@functools.cache
def shader_source(name: str, package: str) -> str:
    """The text of shader file ``name`` (e.g. ``"object.frag.glsl"``) of ``package`` with its
    includes (from the same package) expanded. Raises ``FileNotFoundError`` for a file that is
    not shipped."""
    return _expand(name, package, ())


def _expand(name: str, package: str, stack: tuple[str, ...]) -> str:
    if name in stack:
        raise ValueError(f"GLSL include cycle: {' → '.join((*stack, name))}")
    path = resources.files(package) / SHADER_DIR / name
    if not path.is_file():
        raise FileNotFoundError(f"no shader {name!r} in {package}/{SHADER_DIR}")
    text = path.read_text(encoding="utf-8")
    return INCLUDE.sub(lambda m: _expand(m.group(1), package, (*stack, name)), text)
