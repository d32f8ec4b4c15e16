"""Real-time (OpenGL) rendering, headless on EGL.

* :mod:`ibl_dr.core.gl` — the GL layer: an offscreen context made through pyrender's EGL
  platform (:class:`~ibl_dr.core.gl.GLContext`), float framebuffers with a depth–stencil
  buffer, shader programs and mesh vertex arrays, in plain PyOpenGL.
* :mod:`ibl_dr.offline.normals` — the paper's two-pass normal env map (Jensen et al. 2006).

Nothing is imported here, so ``import ibl_dr.render`` does not load OpenGL; import the
submodules (after ``ibl_dr``, which selects EGL when headless — automatic, since it is the
parent package).
"""
