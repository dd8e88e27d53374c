"""RefinementHead and its parts: the two input wirings (the paper's and context_corr), shapes,
closed-form outputs, GRU equations, state, gradients, autocast, injected parts and the analytic
parameter count."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from geovit.heads import (
    FlowHead,
    MaskHead,
    MotionEncoder,
    RefinementHead,
    RefinementState,
    SepConvGRU,
)

GRID = (3, 5)  # odd feature grid (h, w)
CHANNELS = 16  # tiny encoder width; the real ViT-L width is only used for the parameter count


def inputs(
    out_channels: int, factor: int, batch: int = 2, seed: int = 0
) -> tuple[torch.Tensor, ...]:
    """features (B,C,h,w), estimate (B,D,h,w), images (B,3,H,W) in [0, 1]."""
    gen = torch.Generator().manual_seed(seed)
    features = torch.randn(batch, CHANNELS, *GRID, generator=gen)
    estimate = torch.randn(batch, out_channels, *GRID, generator=gen)
    image = torch.rand(batch, 3, GRID[0] * factor, GRID[1] * factor, generator=gen)
    return features, estimate, image


WIRINGS = ("paper", "context_corr")


def make_head(
    out_channels: int = 2, factor: int = 8, scale_values: bool = True, wiring: str = "paper"
) -> RefinementHead:
    torch.manual_seed(0)
    return RefinementHead(
        in_channels=CHANNELS,
        out_channels=out_channels,
        factor=factor,
        scale_values=scale_values,
        inputs=wiring,
    )


def test_the_paper_wiring_is_the_default() -> None:
    head = RefinementHead(in_channels=CHANNELS)
    assert head.inputs == "paper"
    assert head.motion_encoder.in_channels is None and head.motion_encoder.feature_branch is None


@pytest.mark.parametrize("wiring", WIRINGS)
@pytest.mark.parametrize("factor", [8, 16])
@pytest.mark.parametrize("out_channels", [1, 2])
def test_refinement_head_shapes_on_odd_grid(factor: int, out_channels: int, wiring: str) -> None:
    head = make_head(out_channels, factor, wiring=wiring)
    features, estimate, image = inputs(out_channels, factor)
    state = head.init_state(features, image, image)
    assert state.hidden.shape == (2, 128, *GRID)
    if wiring == "paper":
        assert state.context is None
    else:
        assert state.context.shape == (2, 128, *GRID)
    delta, new_state = head(features, estimate, state)
    assert delta.shape == (2, out_channels, GRID[0] * factor, GRID[1] * factor)
    assert isinstance(new_state, RefinementState) and new_state.hidden.shape == state.hidden.shape
    assert head.warps_target and head.out_channels == out_channels and head.factor == factor


@pytest.mark.parametrize("wiring", WIRINGS)
def test_init_state_is_tanh_hidden_and_relu_context_of_one_projection(wiring: str) -> None:
    head = make_head(wiring=wiring)
    features, _, image = inputs(2, 8)
    state = head.init_state(features, image, image)
    projected = F.conv2d(features, head.context_proj.weight, head.context_proj.bias)
    torch.testing.assert_close(state.hidden, torch.tanh(projected[:, :128]))
    if wiring == "paper":
        assert state.context is None  # the source input comes from each step's own features
    else:
        torch.testing.assert_close(state.context, torch.relu(projected[:, 128:]))


def gru_inputs(head: RefinementHead) -> list[torch.Tensor]:
    """Collects the input x of every ``head.gru(h, x)`` call."""
    seen: list[torch.Tensor] = []
    head.gru.register_forward_pre_hook(lambda _, args: seen.append(args[1]))
    return seen


@pytest.mark.parametrize("wiring", WIRINGS)
def test_gru_input_is_the_wirings_source_and_motion_features(wiring: str) -> None:
    # paper: x_t = [relu(P_c(features_t)), motion(g_{t-1})], with this step's features;
    # context_corr: x_t = [relu(P_c(features_1)), motion(g_{t-1}, features_t)]
    head = make_head(wiring=wiring)
    seen = gru_inputs(head)
    features1, estimate, image = inputs(2, 8, seed=0)
    features2, _, _ = inputs(2, 8, seed=1)  # step 2 re-encodes the re-warped pair
    state = head.init_state(features1, image, image)
    _, state = head(features1, estimate, state)
    head(features2, estimate, state)
    context = F.conv2d(features1, head.context_proj.weight[128:], head.context_proj.bias[128:])
    for step, features in enumerate((features1, features2)):
        projected = F.conv2d(features, head.context_proj.weight, head.context_proj.bias)
        if wiring == "paper":
            expected = [torch.relu(projected[:, 128:]), head.motion_encoder(estimate)]
        else:
            expected = [torch.relu(context), head.motion_encoder(estimate, features)]
        torch.testing.assert_close(seen[step], torch.cat(expected, dim=1), rtol=0, atol=1e-6)


def test_paper_wiring_sees_features_only_through_the_source_input() -> None:
    # the paper's motion encoder takes the previous estimate only: with the source half of the
    # projection zeroed, the update no longer depends on this step's features at all
    head = make_head()
    with torch.no_grad():
        head.context_proj.weight[128:].zero_()
        head.context_proj.bias[128:].zero_()
    features, estimate, image = inputs(2, 8, seed=0)
    other, _, _ = inputs(2, 8, seed=1)
    state = head.init_state(features, image, image)
    assert torch.equal(head(features, estimate, state)[0], head(other, estimate, state)[0])
    assert not torch.equal(head(features, 2 * estimate, state)[0], head(features, estimate,
                                                                        state)[0])  # fmt: skip


@pytest.mark.parametrize("wiring", WIRINGS)
def test_zero_flow_head_output_weights_give_zero_delta(wiring: str) -> None:
    head = make_head(wiring=wiring)
    torch.nn.init.zeros_(head.flow_head.conv2.weight)
    torch.nn.init.zeros_(head.flow_head.conv2.bias)
    features, estimate, image = inputs(2, 8)
    delta, _ = head(features, estimate, head.init_state(features, image, image))
    assert torch.equal(delta, torch.zeros_like(delta))


@pytest.mark.parametrize(
    ("scale_values", "expected"), [(True, (-2.0, 12.0)), (False, (-0.25, 1.5))]
)
def test_constant_update_with_uniform_mask_is_convex_upsampled_by_factor(
    scale_values: bool, expected: tuple[float, float]
) -> None:
    # no mock: the real convex_upsample sees a constant low-res update and all-zero logits
    head = make_head(factor=8, scale_values=scale_values)
    with torch.no_grad():
        head.flow_head.conv2.weight.zero_()
        head.flow_head.conv2.bias.copy_(torch.tensor([-0.25, 1.5]))
        head.mask_head.conv2.weight.zero_()
        head.mask_head.conv2.bias.zero_()
    features, estimate, image = inputs(2, 8)
    delta, _ = head(features, estimate, head.init_state(features, image, image))
    want = torch.tensor(expected).view(1, 2, 1, 1).expand(2, 2, 24, 40)
    torch.testing.assert_close(delta, want, rtol=1e-6, atol=0)


@pytest.mark.parametrize("wiring", WIRINGS)
def test_state_is_carried_between_steps(wiring: str) -> None:
    head = make_head(wiring=wiring)
    features, estimate, image = inputs(2, 8)
    state0 = head.init_state(features, image, image)
    delta1, state1 = head(features, estimate, state0)
    delta2, state2 = head(features, estimate, state1)
    assert state1.context is state0.context and state2.context is state0.context
    assert not torch.allclose(state1.hidden, state0.hidden, atol=1e-4)
    assert not torch.allclose(state2.hidden, state1.hidden, atol=1e-4)
    # identical inputs, different hidden state: the update depends on the carried state
    assert not torch.allclose(delta2, delta1, atol=1e-4)


@pytest.mark.parametrize("wiring", WIRINGS)
def test_gradients_reach_every_parameter_in_a_two_step_rollout(wiring: str) -> None:
    factor = 8
    head = make_head(factor=factor, wiring=wiring)
    features, estimate, image = inputs(2, factor)
    target = torch.randn(2, 2, 24, 40, generator=torch.Generator().manual_seed(3))
    state = head.init_state(features, image, image)
    loss = torch.zeros(())
    for step in range(2):
        step_features = features + step  # the model re-encodes the warped pair every step
        delta, state = head(step_features, estimate, state)
        loss = loss + (delta - target).abs().mean()
        estimate = (estimate + F.avg_pool2d(delta, factor) / factor).detach()  # as the model
    loss.backward()
    for name, param in head.named_parameters():
        assert param.grad is not None and param.grad.abs().sum() > 0, name


def test_runs_under_bf16_autocast_close_to_float32() -> None:
    head = make_head()
    features, estimate, image = inputs(2, 8)
    reference, _ = head(features, estimate, head.init_state(features, image, image))
    with torch.autocast("cpu", dtype=torch.bfloat16):
        delta, state = head(features, estimate, head.init_state(features, image, image))
    assert state.hidden.dtype == torch.bfloat16  # the convs did run in bf16
    assert torch.isfinite(delta).all() and torch.isfinite(state.hidden).all()
    scale = reference.abs().max()
    assert (delta.float() - reference).abs().max() < 0.05 * scale


def test_gru_runs_horizontal_pass_then_vertical_pass() -> None:
    torch.manual_seed(0)
    gru = SepConvGRU(hidden_dim=4, input_dim=3)
    h, x = torch.randn(1, 4, *GRID), torch.randn(1, 3, *GRID)
    out = gru(h, x)
    torch.testing.assert_close(out, gru.vertical(gru.horizontal(h, x), x), rtol=0, atol=0)
    assert not torch.allclose(out, gru.horizontal(gru.vertical(h, x), x), atol=1e-4)
    assert gru.horizontal.conv_q.kernel_size == (1, 5) and gru.vertical.conv_q.kernel_size == (5, 1)


def test_gru_gates_follow_the_equations() -> None:
    # z = 0 (bias -1e4, zero weights): h' = h exactly; z = 1: h' = q = tanh(conv_q([r*h, x]))
    torch.manual_seed(0)
    gru = SepConvGRU(hidden_dim=4, input_dim=3)
    h, x = torch.randn(1, 4, *GRID), torch.randn(1, 3, *GRID)
    with torch.no_grad():
        for cell in (gru.horizontal, gru.vertical):
            cell.conv_z.weight.zero_()
            cell.conv_z.bias.fill_(-1e4)
    assert torch.equal(gru(h, x), h)
    cell = gru.horizontal
    with torch.no_grad():
        cell.conv_z.bias.fill_(1e4)
    hx = torch.cat([h, x], dim=1)
    r = torch.sigmoid(F.conv2d(hx, cell.conv_r.weight, cell.conv_r.bias, padding=(0, 2)))
    q = torch.tanh(
        F.conv2d(torch.cat([r * h, x], 1), cell.conv_q.weight, cell.conv_q.bias, padding=(0, 2))
    )
    torch.testing.assert_close(cell(h, x), q)


@pytest.mark.parametrize(("active", "row_only"), [("horizontal", True), ("vertical", False)])
def test_gru_passes_mix_along_rows_then_columns(active: str, row_only: bool) -> None:
    # freeze one pass (z = 0 makes it the identity), perturb one hidden pixel, see where it spreads
    torch.manual_seed(0)
    gru = SepConvGRU(hidden_dim=4, input_dim=3)
    frozen = gru.vertical if active == "horizontal" else gru.horizontal
    with torch.no_grad():
        frozen.conv_z.weight.zero_()
        frozen.conv_z.bias.fill_(-1e4)
    # one pass reaches +-4 pixels: z, r and q see +-2, and q sees r*h, whose r saw +-2 already
    h, x = torch.randn(1, 4, 11, 11), torch.randn(1, 3, 11, 11)
    bumped = h.clone()
    bumped[:, :, 5, 5] += 1.0
    changed = (gru(bumped, x) - gru(h, x)).abs().sum(dim=(0, 1)) > 0  # (11,11)
    expected = torch.zeros(11, 11, dtype=torch.bool)
    if row_only:
        expected[5, 1:10] = True  # kernels (1,5): columns 5 +- 4 of row 5 only
    else:
        expected[1:10, 5] = True  # kernels (5,1): rows 5 +- 4 of column 5 only
    assert torch.equal(changed, expected)


def conv_params(c_in: int, c_out: int, kh: int, kw: int) -> int:
    return c_in * c_out * kh * kw + c_out  # weight + bias


@pytest.mark.parametrize("wiring", WIRINGS)
@pytest.mark.parametrize(("out_channels", "factor"), [(2, 16), (1, 16), (2, 8)])
def test_parameter_count_matches_layer_sizes_for_vit_large(
    out_channels: int, factor: int, wiring: str
) -> None:
    c, hid, ctx, d = 1024, 128, 128, out_channels
    corr = wiring == "context_corr"  # RAFT's correlation branch on the features
    expected = (
        conv_params(c, hid + ctx, 1, 1)  # context projection: 1x1 1024 -> 128 + 128
        + corr * conv_params(c, 256, 1, 1)  # motion encoder, feature branch 1x1 -> 256
        + corr * conv_params(256, 192, 3, 3)  # ... 3x3 -> 192
        + conv_params(d, 128, 7, 7)  # estimate branch 7x7 D -> 128
        + conv_params(128, 64, 3, 3)  # ... 3x3 -> 64
        + conv_params(corr * 192 + 64, 128 - d, 3, 3)  # joint 3x3 -> 128 - D (+ D = 128)
        + 3 * conv_params(hid + ctx + 128, hid, 1, 5)  # GRU horizontal z, r, q
        + 3 * conv_params(hid + ctx + 128, hid, 5, 1)  # GRU vertical z, r, q
        + conv_params(hid, 256, 3, 3)  # flow head 3x3 -> 256
        + conv_params(256, d, 3, 3)  # ... 3x3 -> D
        + conv_params(hid, 256, 3, 3)  # mask head 3x3 -> 256
        + conv_params(256, 9 * factor * factor, 1, 1)  # ... 1x1 -> 9 factor^2
    )
    head = RefinementHead(in_channels=c, out_channels=d, factor=factor, inputs=wiring)
    assert sum(p.numel() for p in head.parameters()) == expected
    if (d, factor) == (2, 16):  # context_corr: the number the model issue reports for ViT-L
        assert expected == {"context_corr": 4_006_656, "paper": 3_083_968}[wiring]


@pytest.mark.parametrize("wiring", WIRINGS)
def test_injected_parts_are_used(wiring: str) -> None:
    feature_channels = CHANNELS if wiring == "context_corr" else None
    motion = MotionEncoder(in_channels=feature_channels, estimate_channels=2, out_channels=64)
    gru = SepConvGRU(hidden_dim=32, input_dim=16 + 64, kernel_size=3)
    head = RefinementHead(
        in_channels=CHANNELS,
        inputs=wiring,
        factor=4,
        hidden_dim=32,
        context_dim=16,
        motion_encoder=motion,
        gru=gru,
        flow_head=FlowHead(in_channels=32, hidden_dim=8),
        mask_head=MaskHead(in_channels=32, hidden_dim=8, factor=4),
    )
    assert head.motion_encoder is motion and head.gru is gru
    features, estimate, image = inputs(2, 4)
    delta, state = head(features, estimate, head.init_state(features, image, image))
    assert delta.shape == (2, 2, 12, 20) and state.hidden.shape == (2, 32, *GRID)


@pytest.mark.parametrize(
    ("parts", "message"),
    [
        ({"gru": SepConvGRU(hidden_dim=128, input_dim=200)}, r"gru.input_dim is 200, expected 256"),
        ({"flow_head": FlowHead(out_channels=1)}, r"flow_head.out_channels is 1, expected 2"),
        ({"mask_head": MaskHead(factor=8)}, r"mask_head.factor is 8, expected 16"),
        ({"motion_encoder": MotionEncoder(in_channels=8)}, r"in_channels is 8, expected None"),
        (  # the paper's wiring has no feature branch in the motion encoder
            {"motion_encoder": MotionEncoder(in_channels=CHANNELS)},
            r"motion_encoder.in_channels is 16, expected None \(inputs='paper'\)",
        ),
        (
            {"inputs": "context_corr", "motion_encoder": MotionEncoder()},
            r"motion_encoder.in_channels is None, expected 16 \(inputs='context_corr'\)",
        ),
        ({"inputs": "cost_volume"}, r"inputs must be 'paper' or 'context_corr', got 'cost_volume'"),
    ],
)
def test_mismatched_injected_parts_are_rejected(parts: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        RefinementHead(in_channels=CHANNELS, **parts)


def test_motion_encoder_refuses_features_it_has_no_branch_for() -> None:
    _, estimate, _ = inputs(2, 8)
    features = torch.zeros(2, CHANNELS, *GRID)
    with pytest.raises(ValueError, match=r"in_channels=None\) takes the estimate only"):
        MotionEncoder()(estimate, features)
    with pytest.raises(ValueError, match=r"in_channels=16\) needs this step's features"):
        MotionEncoder(in_channels=CHANNELS)(estimate)


def test_forward_rejects_mismatched_inputs() -> None:
    head = make_head(wiring="context_corr")
    features, estimate, image = inputs(2, 8)
    state = head.init_state(features, image, image)
    with pytest.raises(ValueError, match=r"features \(B,16,h,w\).*got \(2, 8, 3, 5\)"):
        head(features[:, :8], estimate, state)
    with pytest.raises(ValueError, match=r"estimate \(2, 2, 3, 5\).*got \(2, 2, 3, 4\)"):
        head(features, estimate[..., :4], state)
    with pytest.raises(ValueError, match=r"state grid \(2, 128, 3, 4\)"):
        head(features, estimate, RefinementState(state.hidden[..., :4], state.context[..., :4]))
    with pytest.raises(ValueError, match=r"inputs='context_corr'\) got a state without a context"):
        head(features, estimate, RefinementState(state.hidden, None))
    with pytest.raises(ValueError, match=r"inputs='paper'\) got a state with a context"):
        make_head()(features, estimate, state)
