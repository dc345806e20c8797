"""Structure-from-Motion: camera init, SIFT features, matching, incremental mapping (via pycolmap)."""
