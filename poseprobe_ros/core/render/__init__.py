"""Volume rendering of the object field inside the probe's AABB (w(t_i) = T(t_i) alpha(t_i))."""
