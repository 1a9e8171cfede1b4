"""The pose probe: cuboid template field T, ray casting (eq:find_t, eq:inter_surface), meshing."""
