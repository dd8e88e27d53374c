"""Geometry ops shared by the model, losses, datasets and evaluation: one copy of each.

Pixel-centre convention: integer coordinates are pixel centres (``0 .. W-1``), as
``grid_sample(..., align_corners=True)``. Flow ``(B,2,H,W)`` in pixels, channel 0 = x (right),
1 = y (down); disparity ``(B,1,H,W)`` >= 0 px (left reference); depth ``(B,1,H,W)`` camera z;
valid masks bool.
"""

from geovit.ops.convergence import mean_update_magnitude
from geovit.ops.geometry import (
    Reprojection,
    depth_to_flow,
    disparity_to_flow,
    flow_to_depth,
    flow_to_disparity,
    inverse_3x3,
    reproject,
)
from geovit.ops.grid import coords_grid, warp
from geovit.ops.padding import PadMode, PadToMultiple
from geovit.ops.tiling import TiledInference, Weighting
from geovit.ops.upsample import convex_upsample, upsample_bilinear

__all__ = [
    "PadMode",
    "PadToMultiple",
    "Reprojection",
    "TiledInference",
    "Weighting",
    "convex_upsample",
    "coords_grid",
    "depth_to_flow",
    "disparity_to_flow",
    "flow_to_depth",
    "flow_to_disparity",
    "inverse_3x3",
    "mean_update_magnitude",
    "reproject",
    "upsample_bilinear",
    "warp",
]
