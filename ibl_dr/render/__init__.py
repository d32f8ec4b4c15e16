"""Real-time (OpenGL) rendering of the virtual objects into a camera frame, headless on EGL
(Jensen, Andersen & Madsen 2006), on the GL layer :mod:`ibl_dr.core.gl`.

* :mod:`~ibl_dr.render.frame` — a frame's :class:`~ibl_dr.render.frame.Lighting`, the camera's
  projection, the sun's disc; :mod:`~ibl_dr.render.composite` — the rendered layer, its
  supersampling resolve and composite over the frame.
* :mod:`~ibl_dr.render.realtime` — :class:`~ibl_dr.render.realtime.RealtimeRenderer`, whose
  passes are :mod:`~ibl_dr.render.passes` (depth, ambient, shadow volumes, sun) and
  :mod:`~ibl_dr.render.darkening` (real surfaces), on the GPU resources of
  :mod:`~ibl_dr.render.gpu_resources`; GLSL in ``shaders/*.glsl`` (:mod:`ibl_dr.core.glsl`).
* :mod:`~ibl_dr.render.shadow_volume` — casters, repair, shadow volumes;
  :mod:`~ibl_dr.render.mitsuba_check` — the same lighting model ray-traced, for the checks.

Nothing is imported here, so ``import ibl_dr.render`` does not load OpenGL; import the
submodules (after ``ibl_dr``, which selects EGL when headless — automatic, since it is the
parent package).
"""
