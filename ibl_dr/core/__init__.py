"""The foundations every stage uses: conventions (frames, the equirect mapping, units), geometry,
spherical harmonics and env maps, files (EXR, meshes, atomic writes), display transforms, the
compute back ends and compiled kernels, headless OpenGL, default folders."""
