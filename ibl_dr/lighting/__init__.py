"""What the estimate lights: the relit env map, the irradiance volume, the objects' light exchange
with the real scene."""
