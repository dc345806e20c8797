"""Configuration of the dense stages and the `--quality draft|normal|high` presets."""

from __future__ import annotations

from dataclasses import dataclass, replace

QUALITIES = ("draft", "normal", "high")


@dataclass(frozen=True)
class DenseConfig:
    """Options of undistortion, per-view depth estimation and depth filtering."""

    max_image_size: int = 800
    """Longest side (px) of the images depth is estimated on (0 = the undistorted images as they are)."""
    num_neighbours: int = 3
    """Stereo partners per reference view (rectified semi-global matching against each)."""
    stereo_max_size: int = 0
    """Semi-global matching runs on each rectified pair resized as a view of this longest side (px) would be
    (0 = the working size), the sub-pixel refinement at the working size from that disparity brought back
    up: matching costs pixels x disparities (640 px against 800: 0.51 of it), the refinement keeps the
    precision of the working size."""
    min_angle_deg: float = 2.0
    """Smallest triangulation angle (deg) between a view and a partner, from their shared SfM points."""
    max_angle_deg: float = 45.0
    """Largest triangulation angle (deg) for a partner."""
    max_disparities: int = 256
    """Cap on disparity hypotheses per pair (rounded up to a multiple of 16)."""
    block_size: int = 3
    """Matching window (px) of the semi-global matcher (odd)."""
    uniqueness: int = 5
    """StereoSGBM uniqueness ratio (percent margin of the best cost over the second best)."""
    min_texture_std: float = 1.0
    """Pixels whose texture_window neighbourhood has a grey-level std below this are left unknown (0 = keep
    all). SGM carries depth across weakly textured areas, which is right on walls but wrong in the sky next
    to a roof: there every view makes the same error and the consistency filters cannot see it."""
    texture_window: int = 9
    """Window (px) of the texture test."""
    lone_pair: bool = True
    """A pixel that only one stereo pair resolves keeps that pair's depth (see stereo.combine_pairs); the
    geometric filter still needs another view to agree with it. Off: every depth needs two agreeing pairs."""
    edge_erosion_px: int = 2
    """Pixels within this many px of a farther surface (a depth jump over edge_jump) are left unknown: block
    matching spreads the front surface over them (0 = keep)."""
    edge_jump: float = 0.1
    """Relative depth difference that makes a depth edge for edge_erosion_px."""
    pair_agreement: float = 0.01
    """Relative depth tolerance for two pairs (or two views) to agree."""
    min_consistent_views: int = 1
    """Geometric filter: a depth is kept when it agrees with at least this many other views (on top of the
    two agreeing stereo pairs it already needs; 2 trades completeness for fewer far outliers)."""
    filter_neighbours: int = 6
    """Views checked by the geometric filter (the best-overlapping ones)."""
    free_space_margin: float = 0.05
    """Geometric filter, visibility: a checked view whose depth at a point's projection (and in the 3 x 3
    pixels around it) is farther than the point by more than this (relative) sees through the point
    (0 = no visibility check)."""
    free_space_views: int = 1
    """A depth is dropped when at least this many checked views see through it (free_space_margin)."""


_PRESETS = {
    "draft": dict(max_image_size=640, num_neighbours=2, max_disparities=192),
    "normal": dict(max_image_size=800, num_neighbours=4, max_disparities=256, stereo_max_size=640),
    "high": dict(max_image_size=0, num_neighbours=5, max_disparities=384, filter_neighbours=8),
}


def dense_config_for_quality(quality: str, **overrides) -> DenseConfig:
    """The DenseConfig of a quality preset, with `overrides` applied."""
    if quality not in _PRESETS:
        raise ValueError(f"quality must be one of {QUALITIES}, got {quality!r}")
    return replace(DenseConfig(**_PRESETS[quality]), **overrides)
