"""Per camera frame (Jensen et al. 2006, sec. 5): frames, samples, the Pa/Pd estimate and its
uncertainty, the temporal filter."""
