"""The RGB-D method: sequence readers, point-to-plane ICP tracking, TSDF fusion, depth-based occlusion."""
