"""First poses: mask alignment of view 0, matching, 2D-3D lifting and PnP (incremental pose optimization)."""
