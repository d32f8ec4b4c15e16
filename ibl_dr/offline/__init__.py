"""Once per scene (Jensen et al. 2006, sec. 4): G-buffers, the sun and sky of the capture, albedo,
sky weight, sun bounce, shadow and normal maps, and the maps folder."""
