"""Options of the texturing stage (own module: the stage and its per-view tasks both read them)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class TextureConfig:
    """Options of the texturing stage."""

    max_image_size: int = 0
    """Texture from the undistorted photos downscaled to this longer side (0 = their full size)."""
    page_size: int = 4096
    """Largest texture page side (texels)."""
    pad: int = 2
    """Photo pixels kept around each patch's crop (bilinear and mip-map filtering at patch borders)."""
    depth_tolerance: float = 0.01
    """A face point counts as visible when no farther than (1 + this) x the mesh's depth in that view."""
    min_cos: float = 0.1
    """Views that see a face at more than acos(min_cos) from its normal are not used for it."""
    visibility_size: int = 1024
    """Longer side (px) of the z-buffers of the visibility test."""
    smoothness: float = 0.5
    """Label smoothing: cost of a neighbouring face with another photo (a face's best view costs 0, a view
    with half its best area 0.5)."""
    iterations: int = 10
    """Label smoothing iterations."""
    consistency_threshold: float = 60.0
    """A view whose colour of a face is farther than this (RGB, 0-255) from the median of the views that see it
    is not used for it (occluders the mesh lacks); 0 = no check."""
    level_seams: bool = True
    """Additive colour correction across seams."""
    level_smoothness: float = 1.0
    """Weight of the correction's smoothness inside a patch against its agreement at the seams."""
    consensus_weight: float = 0.6
    """Weight of the pull of each patch's levelled colour towards the mean of the photos that see it (their
    exposure and white balance differ; 0 = levelling only across seams)."""
    image_format: str = "jpg"
    """Texture page format: jpg (quality 92) or png."""
