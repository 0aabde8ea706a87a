"""The trajectory model: shapes, parameter counts, the three-camera fusion, the action encoding."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch.nn import functional

from e2e_scale.errors import UserError
from e2e_scale.model.encoding import encode_actions
from e2e_scale.model.network import ModelSpec, TrajectoryModel, parameter_counts

THREE = ("front", "left", "right")


@pytest.mark.parametrize("cameras", [("front",), THREE])
def test_output_shape_is_15_waypoints(cameras):
    torch.manual_seed(0)
    spec = ModelSpec(cameras=cameras, planner_width=64)
    model = TrajectoryModel(spec).eval()
    out = model(torch.rand(2, len(cameras), 3, 32, 64), torch.zeros(2, spec.action_dim), torch.ones(2, 3))
    assert out.shape == (2, 15, 2)
    assert torch.isfinite(out).all()


def test_parameter_counts_match_the_paper():
    rn18 = parameter_counts(TrajectoryModel(ModelSpec(backbone="rn18")))
    rn50 = parameter_counts(TrajectoryModel(ModelSpec(backbone="rn50")))
    assert rn18["encoder"] == pytest.approx(11.2e6, rel=0.01)  # paper: 11.2 M
    assert rn50["encoder"] == pytest.approx(24.3e6, rel=0.02)  # paper: 24.3 M (ResNet-50 + projection)
    assert rn18["prediction"] == rn50["prediction"] == pytest.approx(7.2e6, rel=0.05)  # paper: 7.2 M
    assert rn50["total"] == pytest.approx(31.5e6, rel=0.01)  # paper: 31.5 M
    small = parameter_counts(TrajectoryModel(ModelSpec(planner_width=256)))
    assert small["prediction"] < rn18["prediction"] / 3
    three = parameter_counts(TrajectoryModel(ModelSpec(cameras=THREE)))
    assert three["camera_fusion"] == 2 * (4 * 512 * 512 + 4 * 512)  # two separate MHA layers
    assert three["prediction"] == rn18["prediction"]


def _attend_one_token(mha: torch.nn.MultiheadAttention, key: torch.Tensor) -> torch.Tensor:
    """Attention onto a single token: softmax is 1, so the output is out_proj(W_v k + b_v)."""
    d = key.shape[-1]
    w_v, b_v = mha.in_proj_weight[2 * d :], mha.in_proj_bias[2 * d :]
    return functional.linear(functional.linear(key, w_v, b_v), mha.out_proj.weight, mha.out_proj.bias)


def test_three_camera_fusion_is_front_plus_two_cross_attentions():
    torch.manual_seed(1)
    model = TrajectoryModel(ModelSpec(cameras=THREE, planner_width=64)).eval()
    feats = torch.randn(4, 3, 512)
    fused = model.perception.fuse(feats)
    p = model.perception
    by_hand = (
        feats[:, 0]
        + _attend_one_token(p.attn_left.attn, feats[:, 1])
        + _attend_one_token(p.attn_right.attn, feats[:, 2])
    )
    torch.testing.assert_close(fused, by_hand, rtol=1e-5, atol=1e-5)
    swapped = feats[:, [0, 2, 1]]  # separate layers: left and right are not interchangeable
    assert not torch.allclose(p.fuse(swapped), fused, atol=1e-4)
    front_only = TrajectoryModel(ModelSpec(planner_width=64)).perception
    torch.testing.assert_close(front_only.fuse(feats[:, :1]), feats[:, 0])


def test_action_encoding():
    bins = (0.0, 10.0, 50.0)
    enc = encode_actions(
        ["lane_keep", "lane_change_left", "lane_change_right", "turn", "turn"],
        np.array([np.nan, 5.0, 12.0, 80.0, 10.0]),
        np.array([np.nan, 0.0, 0.0, 90.0, -45.0]),
        bins,
    )
    assert enc.shape == (5, 3 + 3 + 2)
    np.testing.assert_array_equal(enc[0], [0, 0, 0, 0, 0, 0, 0, 1])  # lane keep: all zero, θ = 0
    np.testing.assert_array_equal(enc[1, :6], [1, 0, 0, 1, 0, 0])
    np.testing.assert_array_equal(enc[2, :6], [0, 1, 0, 0, 1, 0])
    np.testing.assert_allclose(enc[3], [0, 0, 1, 0, 0, 1, 1, 0], atol=1e-7)
    np.testing.assert_allclose(enc[4, 6:], [-np.sqrt(0.5), np.sqrt(0.5)], atol=1e-6)
    with pytest.raises(ValueError, match="unknown action"):
        encode_actions(["u_turn"], np.array([1.0]), np.array([0.0]), bins)


def test_bad_spec_is_a_user_error():
    with pytest.raises(UserError, match="backbone=rn34"):
        TrajectoryModel(ModelSpec(backbone="rn34"))
    with pytest.raises(UserError, match="cameras"):
        TrajectoryModel(ModelSpec(cameras=("front", "left")))


def test_constant_velocity_prior_starts_as_the_baseline_and_learns_offsets():
    from e2e_scale.training.metrics import constant_velocity
    from e2e_scale.training.samples import waypoint_times

    spec = ModelSpec(planner_width=32, prior="constant_velocity")
    model = TrajectoryModel(spec).eval()
    images = torch.rand(2, 1, 3, 24, 64)
    kin = torch.tensor([[12.0, 0.3, 0.0], [25.0, -1.0, 0.1]])
    action = torch.zeros(2, spec.action_dim)
    with torch.no_grad():
        out = model(images, action, kin).numpy()
    np.testing.assert_allclose(out, constant_velocity(kin[:, 0].numpy(), waypoint_times()), atol=1e-5)
    with pytest.raises(UserError):
        TrajectoryModel(ModelSpec(prior="ballistic"))


def test_memory_format_changes_the_layout_not_the_output():
    """The loader's H x W x 3 frames reach the encoder in its own layout, whichever is set, and every
    layout computes the same trajectory (to rounding)."""
    torch.manual_seed(0)
    spec = ModelSpec(planner_width=64)
    model = TrajectoryModel(spec).eval()
    hwc = torch.rand(2, 1, 24, 64, 3)
    images = hwc.permute(0, 1, 4, 2, 3)  # what the loader hands the model: channels-last in stride only
    args = (torch.zeros(2, spec.action_dim), torch.ones(2, 3))
    seen = []
    hook = model.perception.encoder.conv1.register_forward_pre_hook(lambda _m, inp: seen.append(inp[0]))
    with torch.no_grad():
        ref = model(images, *args)
        assert seen[-1].is_contiguous()
        model.set_memory_format("channels_last")
        out = model(images, *args)
        assert seen[-1].is_contiguous(memory_format=torch.channels_last)
        assert model.perception.encoder.conv1.weight.is_contiguous(memory_format=torch.channels_last)
    hook.remove()
    assert torch.allclose(ref, out, atol=1e-4)
    with pytest.raises(UserError, match="memory_format"):
        model.set_memory_format("nhwc")
