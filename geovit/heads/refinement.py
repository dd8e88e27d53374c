"""GeoViT's recurrent decoder F_dec: RAFT's update block without a cost volume.

The paper (optical flow, "Architecture"): the ConvGRU "takes two inputs: a source image
representation and flow features from the previous step (extracted by a motion encoder)", and
Eq. 1 gives the decoder this step's encoder output, ``F_dec(F_enc(I1, warp(I2, g_{t-1})),
g_{t-1})``. So by default (``inputs="paper"``) the GRU input at step t is::

    x_t = [relu(P_c(features_t)), motion_encoder(g_{t-1})]

with ``features_t`` the ViT's source-frame output of step t (re-encoded after the warp) and
``P_c`` the context half of a 1x1 projection. ``inputs="context_corr"`` is the earlier wiring,
RAFT's own: a constant context ``relu(P_c(features_1))`` from step 1, and a motion encoder that
also runs RAFT's correlation branch on ``features_t`` (where RAFT has its correlation lookup).

Parts (sizes from REFERENCE.md section 7, i.e. RAFT's ``BasicUpdateBlock``):

- :class:`MotionEncoder`: the flow branch (7x7 D -> 128, 3x3 -> 64) on the previous estimate,
  joint 3x3 -> 128 - D, concatenated with the estimate itself (128 channels in all, RAFT's
  126 + 2 for flow). With ``in_channels`` set (``context_corr``) also RAFT's correlation branch
  (1x1 -> 256, 3x3 -> 192) on the step's source-frame ViT features, joined before the 3x3.
- :class:`~geovit.heads.convgru.SepConvGRU`: hidden 128, a horizontal pass (kernels (1,5))
  then a vertical pass ((5,1)): 3 + 3 convolutions, the paper's "six convolutional layers".
- :class:`FlowHead`: 3x3 -> 256, ReLU, 3x3 -> D.
- :class:`MaskHead`: 3x3 -> 256, ReLU, 1x1 -> 9 * factor^2, scaled by 0.25.

:class:`RefinementHead` composes them. One 1x1 projection of the features to ``hidden_dim +
context_dim`` (256 = 128 + 128) plays RAFT's context encoder: its tanh hidden half initialises
the GRU state from the first step's features (the paper does not say how the state starts;
this is RAFT's rule), its ReLU context half is the GRU's source input. The hidden state keeps
its autograd graph from step to step (RAFT does; :class:`geovit.model.GeoViT` detaches only the
estimate). The low-resolution update is upsampled by :func:`geovit.ops.convex_upsample`.
"""

from __future__ import annotations

from typing import Literal, NamedTuple

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from geovit.heads._inputs import check_estimate, check_features
from geovit.heads.convgru import SepConvGRU
from geovit.ops import convex_upsample

__all__ = [
    "FlowHead",
    "MaskHead",
    "MotionEncoder",
    "RefinementHead",
    "RefinementInputs",
    "RefinementState",
    "SepConvGRU",
]

#: what the GRU sees besides its hidden state (module docstring): ``"paper"`` = this step's
#: source features + motion features of the previous estimate; ``"context_corr"`` = the constant
#: step-1 context + motion features of the estimate and of this step's source features
RefinementInputs = Literal["paper", "context_corr"]


class RefinementState(NamedTuple):
    """Recurrent state of :class:`RefinementHead` (a NamedTuple, so it passes through
    ``torch.utils.checkpoint`` and ``torch.compile`` as plain tensors).

    Attributes:
        hidden: ``(B,hidden_dim,h,w)`` GRU hidden state, updated at every step.
        context: ``(B,context_dim,h,w)`` ReLU context input from the step-1 features, constant,
            with ``inputs="context_corr"``; None with ``inputs="paper"`` (the source input is
            projected from each step's own features).
    """

    hidden: Tensor
    context: Tensor | None = None


class MotionEncoder(nn.Module):
    """Encodes the previous estimate (the paper's "flow features from the previous step"),
    optionally together with this step's source features (``context_corr`` wiring).

    Args:
        estimate_channels: D of the estimate (2 flow/stereo, 1 depth).
        in_channels: None (default, the paper): the estimate alone. Else the feature channels C
            (encoder ``embed_dim``) of a feature branch, RAFT's correlation branch applied to
            the source features in place of correlation.
        feature_dims: widths of the feature branch (1x1, then 3x3); unused when
            ``in_channels`` is None.
        estimate_dims: widths of the estimate branch (7x7, then 3x3), RAFT's flow branch.
        out_channels: output width; the joint conv gives ``out_channels - D`` and the estimate
            is appended (RAFT keeps the raw flow in the motion features).
    """

    def __init__(
        self,
        *,
        estimate_channels: int = 2,
        in_channels: int | None = None,
        feature_dims: tuple[int, int] = (256, 192),
        estimate_dims: tuple[int, int] = (128, 64),
        out_channels: int = 128,
    ) -> None:
        super().__init__()
        if out_channels <= estimate_channels:
            raise ValueError(
                f"MotionEncoder needs out_channels > estimate_channels, got "
                f"out_channels={out_channels}, estimate_channels={estimate_channels}"
            )
        self.in_channels = in_channels
        self.estimate_channels = estimate_channels
        self.out_channels = out_channels
        self.feature_branch = None
        feature_width = 0
        if in_channels is not None:
            self.feature_branch = nn.Sequential(
                nn.Conv2d(in_channels, feature_dims[0], 1),
                nn.ReLU(inplace=True),
                nn.Conv2d(feature_dims[0], feature_dims[1], 3, padding=1),
                nn.ReLU(inplace=True),
            )
            feature_width = feature_dims[1]
        self.estimate_branch = nn.Sequential(
            nn.Conv2d(estimate_channels, estimate_dims[0], 7, padding=3),
            nn.ReLU(inplace=True),
            nn.Conv2d(estimate_dims[0], estimate_dims[1], 3, padding=1),
            nn.ReLU(inplace=True),
        )
        self.joint = nn.Sequential(
            nn.Conv2d(
                feature_width + estimate_dims[1], out_channels - estimate_channels, 3, padding=1
            ),
            nn.ReLU(inplace=True),
        )

    def forward(self, estimate: Tensor, features: Tensor | None = None) -> Tensor:
        """``estimate (B,D,h,w)`` (feature-grid units) and, exactly when the encoder has a
        feature branch (``in_channels`` set), ``features (B,C,h,w)`` ->
        ``(B,out_channels,h,w)``, the last D channels being ``estimate``."""
        if (features is None) != (self.feature_branch is None):
            wants = "needs this step's features" if features is None else "takes the estimate only"
            raise ValueError(f"MotionEncoder(in_channels={self.in_channels}) {wants}")
        branches = [self.estimate_branch(estimate)]  # (B,estimate_dims[1],h,w)
        if self.feature_branch is not None:
            branches.insert(0, self.feature_branch(features))  # (B,feature_dims[1],h,w)
        motion = self.joint(torch.cat(branches, dim=1))  # (B,out_channels-D,h,w)
        return torch.cat([motion, estimate], dim=1)  # (B,out_channels,h,w)


class FlowHead(nn.Module):
    """Hidden state -> low-resolution update ``(B,D,h,w)`` in feature-grid units.

    Args:
        in_channels: hidden state width; hidden_dim: middle width (256); out_channels: D.
    """

    def __init__(
        self, *, in_channels: int = 128, hidden_dim: int = 256, out_channels: int = 2
    ) -> None:
        super().__init__()
        self.in_channels = in_channels
        self.out_channels = out_channels
        self.conv1 = nn.Conv2d(in_channels, hidden_dim, 3, padding=1)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = nn.Conv2d(hidden_dim, out_channels, 3, padding=1)

    def forward(self, hidden: Tensor) -> Tensor:
        """``(B,in_channels,h,w)`` -> ``(B,out_channels,h,w)``."""
        return self.conv2(self.relu(self.conv1(hidden)))


class MaskHead(nn.Module):
    """Hidden state -> convex-upsampling logits ``(B,9*factor^2,h,w)``.

    The 0.25 scale is RAFT's ("scale mask to balance gradients"): it damps the logits' gradient
    relative to the flow head's, which shares the hidden state.

    Args:
        in_channels: hidden state width; hidden_dim: middle width (256);
        factor: upsampling factor; scale: multiplier of the logits (0.25).
    """

    def __init__(
        self,
        *,
        in_channels: int = 128,
        hidden_dim: int = 256,
        factor: int = 16,
        scale: float = 0.25,
    ) -> None:
        super().__init__()
        self.in_channels = in_channels
        self.factor = factor
        self.scale = scale
        self.conv1 = nn.Conv2d(in_channels, hidden_dim, 3, padding=1)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = nn.Conv2d(hidden_dim, 9 * factor * factor, 1)

    def forward(self, hidden: Tensor) -> Tensor:
        """``(B,in_channels,h,w)`` -> ``(B,9*factor^2,h,w)`` logits (layout of
        :func:`geovit.ops.convex_upsample`)."""
        return self.scale * self.conv2(self.relu(self.conv1(hidden)))


class RefinementHead(nn.Module):
    """ConvGRU refinement head (the paper's default decoder), parts injected or built from sizes.

    Per step (``inputs="paper"``): ``source = relu(P_c(features_t))``,
    ``motion = motion_encoder(estimate)``, ``h = gru(h, [source, motion])``,
    ``delta = convex_upsample(flow_head(h), mask_head(h))``. With ``inputs="context_corr"``:
    ``source`` is the step-1 context throughout and ``motion = motion_encoder(estimate,
    features_t)`` (module docstring).

    Args:
        in_channels: feature channels C (encoder ``embed_dim``, 1024 for ViT-L).
        out_channels: D (2 flow/stereo, 1 depth).
        factor: feature stride in pixels (encoder patch size, 16).
        scale_values: multiply the upsampled update by ``factor`` (pixel quantities); False for
            depth.
        hidden_dim: GRU hidden width (128).
        context_dim: width of the ReLU source/context input (128).
        inputs: the GRU's inputs, ``"paper"`` (default) or ``"context_corr"`` (module
            docstring); the two differ in the motion encoder's feature branch (parameters)
            and in where the source input comes from (none).
        motion_encoder: must map ``estimate (B,D,h,w)`` (``"paper"``) or ``(estimate,
            features (B,C,h,w))`` (``"context_corr"``) to ``(B,M,h,w)`` and expose
            ``in_channels`` (None for ``"paper"``, C otherwise), ``estimate_channels``,
            ``out_channels`` (M).
        gru: must expose ``hidden_dim`` (= ``hidden_dim``) and ``input_dim`` (= context_dim + M).
        flow_head: must map the hidden state to ``(B,D,h,w)``; exposes ``in_channels``,
            ``out_channels``.
        mask_head: must map the hidden state to ``(B,9*factor^2,h,w)``; exposes
            ``in_channels``, ``factor``.
    """

    warps_target: bool = True

    def __init__(
        self,
        *,
        in_channels: int,
        out_channels: int = 2,
        factor: int = 16,
        scale_values: bool = True,
        hidden_dim: int = 128,
        context_dim: int = 128,
        inputs: RefinementInputs = "paper",
        motion_encoder: MotionEncoder | None = None,
        gru: SepConvGRU | None = None,
        flow_head: FlowHead | None = None,
        mask_head: MaskHead | None = None,
    ) -> None:
        super().__init__()
        if inputs not in ("paper", "context_corr"):
            raise ValueError(
                f"RefinementHead: inputs must be 'paper' or 'context_corr', got {inputs!r}"
            )
        self.inputs = inputs
        self.in_channels = in_channels
        self.out_channels = out_channels
        self.factor = factor
        self.scale_values = scale_values
        self.hidden_dim = hidden_dim
        self.context_dim = context_dim
        self.context_proj = nn.Conv2d(in_channels, hidden_dim + context_dim, 1)
        if motion_encoder is None:
            motion_encoder = MotionEncoder(
                estimate_channels=out_channels,
                in_channels=in_channels if inputs == "context_corr" else None,
            )
        if gru is None:
            gru = SepConvGRU(
                hidden_dim=hidden_dim, input_dim=context_dim + motion_encoder.out_channels
            )
        if flow_head is None:
            flow_head = FlowHead(in_channels=hidden_dim, out_channels=out_channels)
        if mask_head is None:
            mask_head = MaskHead(in_channels=hidden_dim, factor=factor)
        self.motion_encoder = motion_encoder
        self.gru = gru
        self.flow_head = flow_head
        self.mask_head = mask_head
        self._check_parts()

    def _check_parts(self) -> None:
        """Injected parts must agree with the sizes; name the first disagreement."""
        motion, gru, flow, mask = self.motion_encoder, self.gru, self.flow_head, self.mask_head
        expected = {  # part attribute: (got, want)
            "motion_encoder.in_channels": (
                motion.in_channels,
                self.in_channels if self.inputs == "context_corr" else None,
            ),
            "motion_encoder.estimate_channels": (motion.estimate_channels, self.out_channels),
            "gru.hidden_dim": (gru.hidden_dim, self.hidden_dim),
            "gru.input_dim": (gru.input_dim, self.context_dim + motion.out_channels),
            "flow_head.in_channels": (flow.in_channels, self.hidden_dim),
            "flow_head.out_channels": (flow.out_channels, self.out_channels),
            "mask_head.in_channels": (mask.in_channels, self.hidden_dim),
            "mask_head.factor": (mask.factor, self.factor),
        }
        for name, (got, want) in expected.items():
            if got != want:
                raise ValueError(
                    f"RefinementHead: {name} is {got}, expected {want} (inputs={self.inputs!r})"
                )

    def _project(self, features: Tensor, part: Literal["hidden", "context"]) -> Tensor:
        """One half of the 1x1 projection ``context_proj``: ``(B,C,h,w)`` ->
        ``(B,hidden_dim,h,w)`` or ``(B,context_dim,h,w)``, before tanh/ReLU (only that half is
        computed)."""
        rows = slice(0, self.hidden_dim) if part == "hidden" else slice(self.hidden_dim, None)
        proj = self.context_proj
        return F.conv2d(features, proj.weight[rows], proj.bias[rows])

    def init_state(self, features: Tensor, image1: Tensor, image2: Tensor) -> RefinementState:
        """State from the first step's features ``(B,C,h,w)``; the images are unused.

        Returns:
            hidden ``tanh(.)`` ``(B,hidden_dim,h,w)`` of the hidden half of the projection of
            ``features``; context ``relu(.)`` ``(B,context_dim,h,w)`` of its context half with
            ``inputs="context_corr"``, None with ``"paper"``.
        """
        check_features("RefinementHead.init_state", features, self.in_channels)
        hidden = torch.tanh(self._project(features, "hidden"))  # (B,hidden_dim,h,w)
        if self.inputs == "paper":
            return RefinementState(hidden=hidden, context=None)
        context = torch.relu(self._project(features, "context"))  # (B,context_dim,h,w)
        return RefinementState(hidden=hidden, context=context)

    def forward(
        self, features: Tensor, estimate: Tensor, state: RefinementState
    ) -> tuple[Tensor, RefinementState]:
        """One refinement step.

        Args:
            features: ``(B,C,h,w)`` source-frame features of this step.
            estimate: ``(B,D,h,w)`` g_{t-1} on the feature grid (flow/stereo in feature-grid
                pixels, depth in its own units).
            state: from :meth:`init_state` or the previous step.

        Returns:
            delta ``(B,D,h*factor,w*factor)`` in full-resolution units (x ``factor`` when
            ``scale_values``), and the new state (updated hidden, same context).
        """
        check_features("RefinementHead", features, self.in_channels)
        check_estimate("RefinementHead", features, estimate, self.out_channels)
        if state.hidden.shape[-2:] != features.shape[-2:]:
            raise ValueError(
                f"RefinementHead state grid {tuple(state.hidden.shape)} does not match "
                f"features {tuple(features.shape)}"
            )
        if (state.context is None) != (self.inputs == "paper"):
            raise ValueError(
                f"RefinementHead(inputs={self.inputs!r}) got a state "
                + ("without" if state.context is None else "with")
                + " a context: it was not made by this head's init_state"
            )
        if self.inputs == "paper":
            source = torch.relu(self._project(features, "context"))  # (B,context_dim,h,w)
            motion = self.motion_encoder(estimate)  # (B,M,h,w)
        else:
            source = state.context  # (B,context_dim,h,w), from step 1
            motion = self.motion_encoder(estimate, features)  # (B,M,h,w)
        hidden = self.gru(state.hidden, torch.cat([source, motion], dim=1))
        delta = convex_upsample(
            self.flow_head(hidden),  # (B,D,h,w)
            self.mask_head(hidden),  # (B,9*factor^2,h,w)
            self.factor,
            scale_values=self.scale_values,
        )  # (B,D,h*factor,w*factor)
        return delta, RefinementState(hidden=hidden, context=state.context)
