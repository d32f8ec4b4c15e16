"""ibl_dr — image-based lighting of virtual objects in real outdoor scenes whose lighting keeps
changing, after the real-time outdoor AR pipeline of Jensen, Andersen and Madsen (2006), with
Mitsuba 3 / Dr.Jit for inverse rendering and references and pyrender/OpenGL for real time.

Importing the package prepares the environment before ``drjit`` or ``OpenGL`` load (libLLVM
path, EGL when headless): see :mod:`ibl_dr.core.backend`.
"""

from ibl_dr.core import backend as _backend

_backend.bootstrap()

__version__ = "0.3.0"
