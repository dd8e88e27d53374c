"""RAFT's queried cost volume with the video ViT as context encoder (paper, decoder ablation).

The paper's "RAFT (ViT context)" row (Sintel train clean/final 0.85/1.99, against 1.43/2.71 for
RAFT and 0.69/1.78 for GeoViT's image warping) keeps RAFT's correlation features and replaces
only RAFT's CNN context encoder by the video ViT. So this head is RAFT's decoder, built from
torchvision's RAFT parts (``torchvision.models.optical_flow.raft``), with one new layer: a
1x1 projection of the ViT features to RAFT's hidden state and context input.

Grids: the ViT features live on the ``1/factor`` grid (1/16); torchvision's feature encoder and
the correlation pyramid on the ``1/8`` grid. The model pads to a multiple of ``factor``, so the
1/8 grid is exactly ``factor / 8`` (= 2) times the feature grid. The head keeps its own 1/8
estimate in its state, as RAFT keeps ``coords1``: the model's estimate on the 1/16 grid is an
area average of convex-upsampled deltas and cannot be brought back to 1/8 without loss.
"""

from __future__ import annotations

import dataclasses
from typing import Literal

import torch
from torch import Tensor, nn
from torch.nn.modules.instancenorm import InstanceNorm2d
from torchvision.models.optical_flow.raft import (
    BottleneckBlock,
    CorrBlock,
    FeatureEncoder,
    FlowHead,
    MaskPredictor,
    MotionEncoder,
    RecurrentBlock,
    ResidualBlock,
    UpdateBlock,
)

from geovit.ops import convex_upsample, coords_grid, upsample_bilinear


@dataclasses.dataclass(frozen=True)
class CostVolumeState:
    """Recurrent state of :class:`CostVolumeHead`, all on the 1/8 grid ``(h8, w8)``.

    Attributes:
        pyramid: the correlation pyramid of ``corr_block.build_pyramid`` (torchvision layout:
            level ``l`` is ``(B*h8*w8, 1, h8/2^l, w8/2^l)``).
        hidden: ``(B,hidden,h8,w8)`` GRU hidden state (tanh of the projected ViT features).
        context: ``(B,context,h8,w8)`` context input (ReLU of the projected ViT features).
        coords0: ``(B,2,h8,w8)`` pixel-centre coordinates of the 1/8 grid.
        estimate: ``(B,2,h8,w8)`` the head's own flow in 1/8-grid pixels: the sum of the 1/8
            deltas it has returned (upsampled), detached as RAFT detaches ``coords1``.
    """

    pyramid: list[Tensor]
    hidden: Tensor
    context: Tensor
    coords0: Tensor
    estimate: Tensor


#: RAFT's two sizes (torchvision's ``raft_large`` / ``raft_small`` numbers)
Preset = Literal["large", "small"]
#: preset -> (hidden, context) channels of the context split
CONTEXT_SPLIT: dict[str, tuple[int, int]] = {"large": (128, 128), "small": (96, 64)}


def raft_feature_encoder(preset: Preset = "large") -> nn.Module:
    """RAFT's feature encoder at 1/8 with instance norm: large = residual blocks, 256 output
    channels; small = bottleneck blocks, 128 output channels."""
    if preset == "small":
        return FeatureEncoder(
            block=BottleneckBlock, layers=(32, 32, 64, 96, 128), norm_layer=InstanceNorm2d
        )
    return FeatureEncoder(
        block=ResidualBlock, layers=(64, 64, 96, 128, 256), norm_layer=InstanceNorm2d
    )


def raft_corr_block(preset: Preset = "large") -> CorrBlock:
    """RAFT's correlation pyramid: 4 levels, lookup radius 4 (large) or 3 (small)."""
    return CorrBlock(num_levels=4, radius=4 if preset == "large" else 3)


def raft_update_block(
    *,
    corr_channels: int,
    hidden_channels: int = 128,
    context_channels: int = 128,
    preset: Preset = "large",
) -> UpdateBlock:
    """RAFT's update block (REFERENCE.md section 7 for large).

    large: motion encoder corr 1x1 -> 256, 3x3 -> 192; flow 7x7 2 -> 128, 3x3 -> 64; joint
    3x3 -> 126 concatenated with the flow (128). Separable ConvGRU (1,5) then (5,1), input =
    context + motion features. Flow head 3x3 -> 256, ReLU, 3x3 -> 2.
    small: motion encoder corr 1x1 -> 96; flow 7x7 -> 64, 3x3 -> 32; joint -> 80 + flow (82);
    one 3x3 ConvGRU; flow head 3x3 -> 128.
    """
    large = preset == "large"
    motion = MotionEncoder(
        in_channels_corr=corr_channels,
        corr_layers=(256, 192) if large else (96,),
        flow_layers=(128, 64) if large else (64, 32),
        out_channels=128 if large else 82,
    )
    gru = {} if large else {"kernel_size": (3,), "padding": (1,)}
    recurrent = RecurrentBlock(
        input_size=context_channels + motion.out_channels, hidden_size=hidden_channels, **gru
    )
    return UpdateBlock(
        motion_encoder=motion,
        recurrent_block=recurrent,
        flow_head=FlowHead(in_channels=hidden_channels, hidden_size=256 if large else 128),
    )


class CostVolumeHead(nn.Module):
    """RAFT decoder with a queried cost volume on CNN features and the ViT as context encoder.

    Follows the head protocol of :class:`geovit.model.GeoViT` with ``warps_target = False``:
    the model encodes ``(image1, image2)`` once and passes the same features at every step;
    the head re-queries its correlation pyramid at ``coords0 + estimate`` instead.

    Parts are injected as in torchvision's ``RAFT``; ``None`` builds those of ``preset``.

    Args:
        in_channels: channels ``C`` of the ViT features (encoder embed dim, 1024 for ViT-L).
        out_channels: must be 2 (flow; stereo runs as 1-D flow). Depth (1) would need a
            camera-aware (epipolar) lookup in the cost volume and is not supported.
        factor: stride of the ViT features (patch size, 16); a multiple of the feature
            encoder's stride (8).
        scale_values: must be True (the head updates a pixel quantity).
        preset: which RAFT the default parts come from: ``"large"`` (the paper's ablation) or
            ``"small"`` (torchvision's ``raft_small`` numbers, about 5x cheaper on a CPU; its
            mask predictor is kept, 3x3 -> 128, so upsampling stays convex).
        hidden_channels, context_channels: RAFT's split of the projected context; ``None``:
            the preset's (128 + 128 large, 96 + 64 small).
        feature_encoder: CNN applied to each image in ``[-1, 1]``; must downsample by 8 (or
            expose ``downsample_factor``). Default: :func:`raft_feature_encoder`.
        corr_block: torchvision ``CorrBlock`` contract: ``build_pyramid(fmap1, fmap2)`` stores
            the pyramid in ``corr_pyramid``, ``index_pyramid(centroids_coords)`` reads it, and
            ``out_channels``. Default :func:`raft_corr_block` (4 levels: needs images of at
            least 128 x 128).
        update_block: ``(hidden, context, corr_features, flow) -> (hidden, delta)`` with
            ``hidden_state_size == hidden_channels``; default :func:`raft_update_block`.
        mask_predictor: hidden ``(B,hidden,h8,w8)`` -> ``(B,9*8*8,h8,w8)`` convex-upsampling
            logits; default torchvision's ``MaskPredictor`` (3x3 -> 256 large / 128 small,
            ReLU, 1x1, x 0.25).
        one_dimensional: stereo as 1-D flow: zero the y of every update, so the head's own
            estimate stays on the epipolar line as the model's does (``StereoGeometry.update``
            zeroes y).
    """

    warps_target = False

    def __init__(
        self,
        *,
        in_channels: int,
        out_channels: int = 2,
        factor: int = 16,
        scale_values: bool = True,
        preset: Preset = "large",
        hidden_channels: int | None = None,
        context_channels: int | None = None,
        feature_encoder: nn.Module | None = None,
        corr_block: nn.Module | None = None,
        update_block: nn.Module | None = None,
        mask_predictor: nn.Module | None = None,
        one_dimensional: bool = False,
    ) -> None:
        super().__init__()
        if out_channels != 2:
            raise ValueError(
                f"CostVolumeHead supports out_channels=2 (flow, stereo as 1-D flow), got "
                f"{out_channels}: depth would need a camera-aware (epipolar) cost-volume lookup, "
                "which is not implemented"
            )
        if not scale_values:
            raise ValueError("CostVolumeHead updates flow in pixels: scale_values must be True")
        if preset not in CONTEXT_SPLIT:
            raise ValueError(f"CostVolumeHead: preset must be one of {sorted(CONTEXT_SPLIT)}, "
                             f"got {preset!r}")  # fmt: skip
        default_hidden, default_context = CONTEXT_SPLIT[preset]
        hidden_channels = default_hidden if hidden_channels is None else hidden_channels
        context_channels = default_context if context_channels is None else context_channels
        if min(in_channels, hidden_channels, context_channels) < 1:
            raise ValueError(
                f"CostVolumeHead needs positive channel counts, got {in_channels=}, "
                f"{hidden_channels=}, {context_channels=}"
            )
        self.feature_encoder = (
            raft_feature_encoder(preset) if feature_encoder is None else feature_encoder
        )
        self.corr_stride = int(getattr(self.feature_encoder, "downsample_factor", 8))
        if factor < self.corr_stride or factor % self.corr_stride:
            raise ValueError(
                f"CostVolumeHead: factor {factor} must be a multiple of the feature encoder's "
                f"stride {self.corr_stride}"
            )
        self.corr_block = raft_corr_block(preset) if corr_block is None else corr_block
        if update_block is None:
            update_block = raft_update_block(
                corr_channels=self.corr_block.out_channels,
                hidden_channels=hidden_channels,
                context_channels=context_channels,
                preset=preset,
            )
        if getattr(update_block, "hidden_state_size", hidden_channels) != hidden_channels:
            raise ValueError(
                f"CostVolumeHead: update_block.hidden_state_size "
                f"{update_block.hidden_state_size} != hidden_channels {hidden_channels}"
            )
        self.update_block = update_block
        if mask_predictor is None:
            mask_hidden = 256 if preset == "large" else 128
            mask_predictor = MaskPredictor(in_channels=hidden_channels, hidden_size=mask_hidden)
        self.mask_predictor = mask_predictor
        # ViT features -> RAFT's context-encoder output (hidden + context). The 1x1 conv runs on
        # the 1/16 grid and its output is then upsampled bilinearly to 1/8: bilinear weights sum
        # to one, so this equals upsampling the 1024-channel features first, at 1/4 of the cost.
        self.context_proj = nn.Conv2d(in_channels, hidden_channels + context_channels, 1)
        self.in_channels, self.out_channels, self.factor = in_channels, out_channels, factor
        self.hidden_channels, self.context_channels = hidden_channels, context_channels
        self.one_dimensional = one_dimensional

    def _check_features(self, features: Tensor) -> None:
        if features.ndim != 4 or features.shape[1] != self.in_channels:
            raise ValueError(
                f"CostVolumeHead expects features (B,{self.in_channels},h,w), "
                f"got {tuple(features.shape)}"
            )

    def init_state(self, features: Tensor, image1: Tensor, image2: Tensor) -> CostVolumeState:
        """Build the correlation pyramid and RAFT's hidden state/context, once per pair.

        Args:
            features: ``(B,C,h,w)`` step-1 ViT features on the ``1/factor`` grid.
            image1, image2: ``(B,3,H,W)`` padded RGB in ``[0, 1]`` with ``H = factor*h``,
                ``W = factor*w``.

        Returns:
            The :class:`CostVolumeState` on the ``(H/8, W/8)`` grid, estimate zero.
        """
        self._check_features(features)
        b, _, h, w = features.shape
        expected = (b, 3, self.factor * h, self.factor * w)
        if tuple(image1.shape) != expected or tuple(image2.shape) != expected:
            raise ValueError(
                f"CostVolumeHead expects images of shape {expected} for features "
                f"{tuple(features.shape)} (factor {self.factor}), got {tuple(image1.shape)} "
                f"and {tuple(image2.shape)}"
            )
        size = (self.factor * h // self.corr_stride, self.factor * w // self.corr_stride)
        # torchvision's RAFT takes images in [-1, 1]; both frames in one batch, as RAFT does
        images = 2.0 * torch.cat([image1, image2], dim=0) - 1.0  # (2B,3,H,W)
        fmap1, fmap2 = self.feature_encoder(images).chunk(2, dim=0)  # each (B,F,H/8,W/8)
        if tuple(fmap1.shape[-2:]) != size:
            raise ValueError(
                f"CostVolumeHead: feature_encoder must downsample by {self.corr_stride}: images "
                f"{tuple(image1.shape)} gave features {tuple(fmap1.shape)}, expected size {size}"
            )
        self.corr_block.build_pyramid(fmap1, fmap2)
        # the pyramid travels in the returned state, not in the (shared) module
        pyramid = list(self.corr_block.corr_pyramid)
        self.corr_block.corr_pyramid = []

        projected = self.context_proj(features)  # (B,hidden+context,h,w)
        projected = upsample_bilinear(projected, size=size, scale_values=False)  # (B,.,h8,w8)
        hidden, context = projected.split([self.hidden_channels, self.context_channels], dim=1)
        # float32 whatever the autocast dtype: bf16 integers are exact only up to 256
        coords0 = coords_grid(b, *size, device=features.device, dtype=torch.float32)
        return CostVolumeState(
            pyramid=pyramid,
            hidden=hidden.tanh(),
            context=context.relu(),
            coords0=coords0,
            estimate=coords0.new_zeros(coords0.shape),
        )

    def forward(
        self, features: Tensor, estimate: Tensor, state: CostVolumeState
    ) -> tuple[Tensor, CostVolumeState]:
        """One RAFT update: look up the pyramid at ``coords0 + state.estimate``, run the GRU.

        Args:
            features: ``(B,C,h,w)`` the step-1 ViT features (only checked: the context was
                taken from them in :meth:`init_state`).
            estimate: ``(B,2,h,w)`` the model's estimate on the ``1/factor`` grid; only its
                shape is checked, the lookup uses the head's own 1/8 estimate (module docstring).
            state: from :meth:`init_state` or the previous call.

        Returns:
            ``(delta, state)``: ``delta`` ``(B,2,H,W)`` flow update in full-resolution pixels
            (the 1/8 update convex-upsampled by 8, values x 8); the new state, whose estimate is
            the old one plus the 1/8 update.
        """
        self._check_features(features)
        b, _, h, w = features.shape
        if tuple(estimate.shape) != (b, 2, h, w):
            raise ValueError(
                f"CostVolumeHead expects estimate (B,2,h,w) = {(b, 2, h, w)} for features "
                f"{tuple(features.shape)}, got {tuple(estimate.shape)}"
            )
        ratio = self.factor // self.corr_stride
        if tuple(state.coords0.shape) != (b, 2, ratio * h, ratio * w):
            raise ValueError(
                f"CostVolumeHead: state grid {tuple(state.coords0.shape)} does not belong to "
                f"features {tuple(features.shape)}"
            )
        flow = state.estimate.detach()  # (B,2,h8,w8); RAFT does not backpropagate through it
        self.corr_block.corr_pyramid = state.pyramid
        try:
            corr = self.corr_block.index_pyramid(state.coords0 + flow)  # (B,corr,h8,w8)
        finally:
            self.corr_block.corr_pyramid = []
        hidden, delta = self.update_block(state.hidden, state.context, corr, flow)
        if self.one_dimensional:
            delta = torch.cat([delta[:, :1], torch.zeros_like(delta[:, 1:])], dim=1)
        mask = self.mask_predictor(hidden)  # (B,9*8*8,h8,w8)
        full = convex_upsample(delta, mask, self.corr_stride)  # (B,2,H,W), full-res pixels
        new_state = dataclasses.replace(state, hidden=hidden, estimate=flow + delta.detach())
        return full, new_state
