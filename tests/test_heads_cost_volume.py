"""CostVolumeHead: RAFT's queried cost volume with ViT context, on tiny torchvision RAFT parts."""

from __future__ import annotations

import pytest
import torch
from torch import Tensor, nn
from torch.nn.modules.instancenorm import InstanceNorm2d
from torchvision.models.optical_flow.raft import (
    CorrBlock,
    FeatureEncoder,
    FlowHead,
    MaskPredictor,
    MotionEncoder,
    RecurrentBlock,
    UpdateBlock,
)

from geovit.heads.cost_volume import CostVolumeHead, CostVolumeState
from geovit.ops import convex_upsample, coords_grid

B, C, H, W = 2, 32, 64, 96  # ViT-like features (B, 32, 4, 6) at 1/16, cost volume at 8 x 12
HIDDEN, CONTEXT = 16, 8


class RecordingCorrBlock(CorrBlock):
    """torchvision's CorrBlock that remembers where it was queried."""

    def __init__(self) -> None:
        super().__init__(num_levels=2, radius=2)  # 2 levels: an 8 x 12 grid is large enough
        self.queries: list[Tensor] = []

    def index_pyramid(self, centroids_coords: Tensor) -> Tensor:
        self.queries.append(centroids_coords.clone())
        return super().index_pyramid(centroids_coords)


def tiny_head(
    *, mask_predictor: nn.Module | None = None, one_dimensional: bool = False
) -> CostVolumeHead:
    corr = RecordingCorrBlock()
    motion = MotionEncoder(
        in_channels_corr=corr.out_channels, corr_layers=(16,), flow_layers=(8, 8), out_channels=16
    )
    update = UpdateBlock(
        motion_encoder=motion,
        recurrent_block=RecurrentBlock(input_size=CONTEXT + 16, hidden_size=HIDDEN),
        flow_head=FlowHead(in_channels=HIDDEN, hidden_size=16),
    )
    return CostVolumeHead(
        in_channels=C,
        hidden_channels=HIDDEN,
        context_channels=CONTEXT,
        feature_encoder=FeatureEncoder(layers=(8, 8, 8, 8, 16), norm_layer=InstanceNorm2d),
        corr_block=corr,
        update_block=update,
        mask_predictor=mask_predictor or MaskPredictor(in_channels=HIDDEN, hidden_size=16),
        one_dimensional=one_dimensional,
    )


def inputs(seed: int = 0) -> tuple[Tensor, Tensor, Tensor]:
    gen = torch.Generator().manual_seed(seed)
    features = torch.randn(B, C, H // 16, W // 16, generator=gen)
    image1 = torch.rand(B, 3, H, W, generator=gen)
    return features, image1, image1.roll(shifts=(1, 2), dims=(2, 3))


def run(head: CostVolumeHead, steps: int) -> tuple[list[Tensor], list[CostVolumeState]]:
    """The model's loop for a warps_target=False head (geovit.model.GeoViT), 1/16 estimate fed."""
    features, image1, image2 = inputs()
    state = head.init_state(features, image1, image2)
    estimate = torch.zeros(B, 2, H, W)
    deltas, states = [], [state]
    for _ in range(steps):
        low = nn.functional.avg_pool2d(estimate, 16) / 16
        delta, state = head(features, low, state)
        estimate = estimate.detach() + delta
        deltas.append(delta)
        states.append(state)
    return deltas, states


def zero_mask_predictor() -> nn.Module:
    """Mask logits all zero: convex upsampling becomes a fixed linear map of the flow."""
    predictor = MaskPredictor(in_channels=HIDDEN, hidden_size=16)
    nn.init.zeros_(predictor.conv.weight)
    nn.init.zeros_(predictor.conv.bias)
    return predictor


def test_shapes_and_state() -> None:
    torch.manual_seed(0)
    head = tiny_head()
    deltas, states = run(head, steps=2)
    assert head.warps_target is False and head.factor == 16 and head.out_channels == 2
    assert all(d.shape == (B, 2, H, W) for d in deltas)
    state = states[0]
    assert state.hidden.shape == (B, HIDDEN, 8, 12) and state.context.shape == (B, CONTEXT, 8, 12)
    assert state.hidden.abs().max() < 1 and state.context.min() >= 0  # tanh / relu split
    assert torch.equal(state.coords0, coords_grid(B, 8, 12))
    assert torch.equal(state.estimate, torch.zeros(B, 2, 8, 12))
    # the pyramid is RAFT's: level 0 holds every 1/8 pixel's correlation with all of image 2
    assert [tuple(level.shape) for level in state.pyramid] == [
        (B * 96, 1, 8, 12),
        (B * 96, 1, 4, 6),
    ]
    assert head.corr_block.corr_pyramid == []  # kept in the state, not in the module


def test_cnn_sees_both_frames_in_minus_one_one() -> None:
    head = tiny_head()
    seen: list[Tensor] = []
    head.feature_encoder.register_forward_pre_hook(lambda _, args: seen.append(args[0]))
    features, image1, image2 = inputs()
    head.init_state(features, image1, image2)
    assert len(seen) == 1  # one batched call, as RAFT does
    torch.testing.assert_close(seen[0], torch.cat([image1, image2]) * 2 - 1, rtol=0, atol=0)


def test_lookup_at_coords0_plus_own_estimate() -> None:
    torch.manual_seed(1)
    head = tiny_head()
    _, states = run(head, steps=3)
    queries = head.corr_block.queries
    assert len(queries) == 3
    for query, state in zip(queries, states[:3], strict=True):
        torch.testing.assert_close(query, coords_grid(B, 8, 12) + state.estimate)
    assert states[1].estimate.abs().max() > 0  # the lookup did move


def test_deltas_accumulate_to_upsampled_internal_estimate() -> None:
    """With a fixed (zero-logit) mask, convex upsampling is linear, so the model's estimate
    (sum of the returned full-res deltas) equals the head's 1/8 estimate upsampled x 8."""
    torch.manual_seed(2)
    head = tiny_head(mask_predictor=zero_mask_predictor())
    deltas, states = run(head, steps=3)
    total = torch.stack(deltas).sum(dim=0)  # (B,2,H,W)
    expected = convex_upsample(states[-1].estimate, torch.zeros(B, 9 * 64, 8, 12), 8)
    torch.testing.assert_close(total, expected, rtol=1e-5, atol=1e-5)
    # and the step-1 delta is 8 x the step-1 internal update, here (zero logits) a local average
    first = convex_upsample(states[1].estimate, torch.zeros(B, 9 * 64, 8, 12), 8)
    torch.testing.assert_close(deltas[0], first)
    assert deltas[0].abs().max() > 0.01


def test_zero_update_gives_zero_delta() -> None:
    torch.manual_seed(3)
    head = tiny_head()
    nn.init.zeros_(head.update_block.flow_head.conv2.weight)
    nn.init.zeros_(head.update_block.flow_head.conv2.bias)
    deltas, states = run(head, steps=2)
    assert all(torch.equal(d, torch.zeros(B, 2, H, W)) for d in deltas)
    assert torch.equal(states[-1].estimate, torch.zeros(B, 2, 8, 12))


def test_one_dimensional_keeps_lookup_on_the_row() -> None:
    torch.manual_seed(5)
    head = tiny_head(one_dimensional=True)
    deltas, states = run(head, steps=2)
    assert all(torch.equal(d[:, 1], torch.zeros(B, H, W)) for d in deltas)
    assert torch.equal(states[-1].estimate[:, 1], torch.zeros(B, 8, 12))
    assert states[-1].estimate[:, 0].abs().max() > 0
    rows = coords_grid(B, 8, 12)[:, 1]
    assert all(torch.equal(q[:, 1], rows) for q in head.corr_block.queries)


def test_in_geovit_encodes_once() -> None:
    """Through the lead's loop: warps_target=False means one encoder call for all steps."""
    from geovit.backbones import VideoViT
    from geovit.model import GeoViT

    torch.manual_seed(6)
    encoder = VideoViT(embed_dim=C, depth=1, num_heads=2)
    calls = []
    encoder.register_forward_hook(lambda *_: calls.append(1))
    model = GeoViT(encoder=encoder, head=tiny_head(), iters=3)
    _, image1, image2 = inputs()
    predictions = model(image1[..., :60, :90], image2[..., :60, :90])  # padded to 64 x 96
    assert len(predictions) == 3 and len(calls) == 1
    assert all(p.shape == (B, 2, 60, 90) for p in predictions)
    assert len(model.head.corr_block.queries) == 3


def test_gradients_reach_context_projection_and_cnn() -> None:
    torch.manual_seed(4)
    head = tiny_head()
    deltas, _ = run(head, steps=2)
    (deltas[-1] ** 2).mean().backward()
    for name, param in [
        ("context_proj", head.context_proj.weight),
        ("feature_encoder", head.feature_encoder.convnormrelu[0].weight),
        ("mask_predictor", head.mask_predictor.conv.weight),
    ]:
        assert param.grad is not None and param.grad.abs().sum() > 0, name


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"out_channels": 1}, "camera-aware"),
        ({"scale_values": False}, "scale_values"),
        ({"factor": 12}, "multiple of the feature encoder's stride 8"),
        ({"hidden_channels": 64}, "hidden_state_size 128 != hidden_channels 64"),
    ],
)
def test_constructor_refuses(kwargs: dict, match: str) -> None:
    options = {"in_channels": 8, **kwargs}
    if "hidden_channels" in kwargs:
        options["update_block"] = UpdateBlock(
            motion_encoder=MotionEncoder(in_channels_corr=4),
            recurrent_block=RecurrentBlock(input_size=8, hidden_size=128),
            flow_head=FlowHead(in_channels=128, hidden_size=8),
        )
    with pytest.raises(ValueError, match=match):
        CostVolumeHead(**options)


def test_input_checks() -> None:
    head = tiny_head()
    features, image1, image2 = inputs()
    with pytest.raises(ValueError, match=r"features \(B,32,h,w\)"):
        head.init_state(features[:, :16], image1, image2)
    with pytest.raises(ValueError, match=r"images of shape \(2, 3, 64, 96\)"):
        head.init_state(features, image1[..., :80], image2[..., :80])
    state = head.init_state(features, image1, image2)
    with pytest.raises(ValueError, match=r"estimate \(B,2,h,w\)"):
        head(features, torch.zeros(B, 1, 4, 6), state)
    with pytest.raises(ValueError, match="state grid"):
        head(features[..., :5], torch.zeros(B, 2, 4, 5), state)


def test_default_parts_are_raft_large() -> None:
    head = CostVolumeHead(in_channels=1024)
    counts = {
        name: sum(p.numel() for p in module.parameters()) for name, module in head.named_children()
    }
    # torchvision raft_large (5,257,536) minus its CNN context encoder, plus the ViT projection
    assert counts == {
        "feature_encoder": 1_066_848,
        "corr_block": 0,
        "update_block": 2_677_760,
        "mask_predictor": 443_200,
        "context_proj": 1024 * 256 + 256,
    }
    assert head.corr_block.out_channels == 4 * 81


def test_small_preset_has_raft_small_parts() -> None:
    """preset="small": torchvision raft_small's feature encoder, correlation lookup (radius 3)
    and update block, parameter for parameter; a mask predictor is kept for convex upsampling."""
    from torchvision.models.optical_flow import raft_small

    head = CostVolumeHead(in_channels=64, factor=8, preset="small")
    reference = raft_small(weights=None)

    def count(module: nn.Module) -> int:
        return sum(p.numel() for p in module.parameters())

    assert count(head.feature_encoder) == count(reference.feature_encoder)
    assert count(head.update_block) == count(reference.update_block)
    assert (head.hidden_channels, head.context_channels) == (96, 64)
    assert head.corr_block.out_channels == 4 * 49  # 4 levels, (2 * 3 + 1)^2
    assert head.mask_predictor.convrelu[0].out_channels == 128
    features, image1, image2 = torch.rand(2, 64, 16, 16), torch.rand(2, 3, 128, 128), torch.rand(
        2, 3, 128, 128
    )
    state = head.init_state(features, image1, image2)
    delta, _ = head(features, torch.zeros(2, 2, 16, 16), state)
    assert delta.shape == (2, 2, 128, 128) and torch.isfinite(delta).all()
    with pytest.raises(ValueError, match=r"preset must be one of \['large', 'small'\]"):
        CostVolumeHead(in_channels=64, factor=8, preset="medium")  # type: ignore[arg-type]
