"""Decoders F_dec that turn source-frame ViT features into full-resolution updates.

Every head follows the protocol :class:`geovit.model.GeoViT` calls: attributes
``out_channels`` (D), ``warps_target`` and ``factor``; ``init_state(features, image1, image2)``
once at step 1; ``forward(features (B,C,h,w), estimate (B,D,h,w), state) -> (delta
(B,D,h*factor,w*factor) in full-resolution units, state)``.
"""

from geovit.heads.convgru import SepConvGRU
from geovit.heads.cost_volume import CostVolumeHead
from geovit.heads.linear import LinearHead
from geovit.heads.refinement import (
    FlowHead,
    MaskHead,
    MotionEncoder,
    RefinementHead,
    RefinementInputs,
    RefinementState,
)

__all__ = [
    "CostVolumeHead",
    "FlowHead",
    "LinearHead",
    "MaskHead",
    "MotionEncoder",
    "RefinementHead",
    "RefinementInputs",
    "RefinementState",
    "SepConvGRU",
]
