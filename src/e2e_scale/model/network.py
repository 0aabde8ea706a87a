"""The paper's trajectory model (§4, appendix "Details on the Perception Module").

Perception: a torchvision ResNet (random init, global average pooling) gives one feature per camera;
with three cameras ``F_img = F_f + CrossAttn_l(F_f, F_l) + CrossAttn_r(F_f, F_r)``. Prediction:
``F_fused = F_img + CrossAttn(F_img, [MLP_action(A), MLP_kin(K)])`` (the residual keeps the image in the
fused feature: with pooled vectors the attention output alone is a mix of the two condition tokens), then
``MLP_traj`` regresses 15 (x, y) waypoints in the ego frame.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import torch
from torch import nn

from e2e_scale.errors import UserError

BACKBONES = {"rn18": ("resnet18", 512), "rn50": ("resnet50", 2048)}
CAMERA_SETS = {"front": ("front",), "three": ("front", "left", "right")}
N_ACTION_TYPES = 3  # lane change left, lane change right, turn (all zero: lane keeping)
PRIORS = ("none", "constant_velocity")
# the encoder's memory layout: a speed choice only (the same maths, other rounding), probed per machine
MEMORY_FORMATS = {"contiguous": torch.contiguous_format, "channels_last": torch.channels_last}


@dataclass(frozen=True)
class ModelSpec:
    """Everything that fixes the network's shape."""

    backbone: str = "rn18"
    cameras: tuple[str, ...] = ("front",)
    token_dim: int = 512  # width of the attention tokens [features]
    heads: int = 8  # attention heads [count]
    planner_width: int = 1024  # hidden width of the prediction MLPs [features]
    planner_layers: int = 2  # hidden layers of each prediction MLP [count]
    distance_bins_m: tuple[float, ...] = field(default=(0.0, 10.0, 20.0, 30.0, 50.0, 75.0, 100.0, 150.0))
    waypoints: int = 15
    output_scale_m: float = 10.0  # the head's outputs are multiplied by this [m]
    kin_scale: tuple[float, float, float] = (10.0, 1.0, 1.0)  # v, a, j are divided by these [SI units]
    prior: str = "none"  # none: waypoints regressed directly (the paper) | constant_velocity: offsets from it
    waypoint_dt_s: float = 0.2  # time between waypoints [s]

    @property
    def action_dim(self) -> int:
        """[D; A; Θ]: distance one-hot, type one-hot, sin/cos of the angle."""
        return len(self.distance_bins_m) + N_ACTION_TYPES + 2

    def check(self) -> None:
        if self.backbone not in BACKBONES:
            raise UserError(f"backbone={self.backbone}: choose one of {', '.join(BACKBONES)}")
        if not self.cameras or self.cameras[0] != "front" or len(self.cameras) not in (1, 3):
            raise UserError(f"cameras={list(self.cameras)}: use [front] or [front, left, right]")
        if self.token_dim % self.heads:
            raise UserError(f"model.token_dim={self.token_dim} must be divisible by model.heads={self.heads}")
        if self.planner_width < 1 or self.planner_layers < 1:
            raise UserError("model.planner_width and model.planner_layers must be >= 1")
        if self.prior not in PRIORS:
            raise UserError(f"model.prior={self.prior}: choose one of {', '.join(PRIORS)}")


def mlp(sizes: Sequence[int]) -> nn.Sequential:
    """Linear layers with ReLU between them (none after the last)."""
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2:
            layers.append(nn.ReLU(inplace=True))
    return nn.Sequential(*layers)


class CrossAttention(nn.Module):
    """Multi-head attention of query vectors onto key/value tokens: the attention output only."""

    def __init__(self, dim: int, heads: int) -> None:
        super().__init__()
        self.attn = nn.MultiheadAttention(dim, heads, batch_first=True)

    def forward(self, query: torch.Tensor, tokens: torch.Tensor) -> torch.Tensor:
        """query (B, d), tokens (B, T, d) -> (B, d)."""
        out, _ = self.attn(query[:, None, :], tokens, tokens, need_weights=False)
        return out[:, 0]


def _resnet(name: str) -> nn.Module:
    import torchvision

    net = getattr(torchvision.models, BACKBONES[name][0])(weights=None)
    net.fc = nn.Identity()  # global average pooling stays; one feature vector per image
    return net


class Perception(nn.Module):
    """Shared ResNet encoder over all cameras, projection to the token width, multi-view fusion."""

    def __init__(self, spec: ModelSpec) -> None:
        super().__init__()
        self.encoder = _resnet(spec.backbone)
        feat = BACKBONES[spec.backbone][1]
        self.project = nn.Identity() if feat == spec.token_dim else nn.Linear(feat, spec.token_dim)
        self.n_cameras = len(spec.cameras)
        if self.n_cameras == 3:
            self.attn_left = CrossAttention(spec.token_dim, spec.heads)
            self.attn_right = CrossAttention(spec.token_dim, spec.heads)

    memory_format = torch.contiguous_format  # the layout the encoder runs in (set_memory_format)

    def features(self, images: torch.Tensor) -> torch.Tensor:
        """images (B, C, 3, H, W) -> per-camera features (B, C, d).

        The batch is laid out as the encoder's weights are first: frames decoded as H x W x 3 and permuted
        arrive channels-last in stride only, and a conv of mixed layouts is slower than either layout
        (docs/benchmarks.md)."""
        b, c = images.shape[:2]
        x = images.flatten(0, 1).contiguous(memory_format=self.memory_format)
        f = self.project(self.encoder(x))
        return f.view(b, c, -1)

    def fuse(self, feats: torch.Tensor) -> torch.Tensor:
        """F_f, or F_f + CrossAttn_l(F_f, F_l) + CrossAttn_r(F_f, F_r)."""
        front = feats[:, 0]
        if self.n_cameras == 1:
            return front
        return front + self.attn_left(front, feats[:, 1:2]) + self.attn_right(front, feats[:, 2:3])

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        return self.fuse(self.features(images))


class Prediction(nn.Module):
    """Action and kinematic MLPs, cross-attention fusion with the image feature, the trajectory MLP."""

    def __init__(self, spec: ModelSpec) -> None:
        super().__init__()
        w, d, n = spec.planner_width, spec.token_dim, spec.planner_layers
        self.mlp_action = mlp([spec.action_dim, *[w] * n, d])
        self.mlp_kin = mlp([3, *[w] * n, d])
        self.fusion = CrossAttention(d, spec.heads)
        self.norm = nn.LayerNorm(d)
        self.mlp_traj = mlp([d, *[w] * (n + 1), 2 * spec.waypoints])
        self.waypoints = spec.waypoints
        self.output_scale = spec.output_scale_m
        self.register_buffer("kin_scale", torch.tensor(spec.kin_scale, dtype=torch.float32), persistent=False)
        self.prior = spec.prior
        if self.prior == "constant_velocity":
            # the head learns what the data adds to kinematics: it starts as the baseline itself
            last = self.mlp_traj[-1]
            nn.init.zeros_(last.weight)
            nn.init.zeros_(last.bias)
            times = torch.arange(1, spec.waypoints + 1, dtype=torch.float32) * spec.waypoint_dt_s
            self.register_buffer("prior_times", times, persistent=False)

    def forward(self, f_img: torch.Tensor, action: torch.Tensor, kin: torch.Tensor) -> torch.Tensor:
        tokens = torch.stack([self.mlp_action(action), self.mlp_kin(kin / self.kin_scale)], dim=1)
        fused = self.norm(f_img + self.fusion(f_img, tokens))
        out = (self.mlp_traj(fused) * self.output_scale).view(-1, self.waypoints, 2)
        if self.prior == "constant_velocity":  # straight ahead at the current speed, plus the learned offset
            forward = kin[:, :1].to(out.dtype) * self.prior_times.to(out.dtype)
            out = out + torch.stack([forward, torch.zeros_like(forward)], dim=-1)
        return out


class TrajectoryModel(nn.Module):
    """images (B, C, 3, H, W) float in [0, 1], action (B, action_dim), kin (B, 3) -> (B, 15, 2) [m]."""

    MEAN = (0.485, 0.456, 0.406)
    STD = (0.229, 0.224, 0.225)

    def __init__(self, spec: ModelSpec) -> None:
        super().__init__()
        spec.check()
        self.spec = spec
        self.perception = Perception(spec)
        self.prediction = Prediction(spec)
        self.register_buffer("mean", torch.tensor(self.MEAN).view(1, 1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(self.STD).view(1, 1, 3, 1, 1), persistent=False)

    def forward(self, images: torch.Tensor, action: torch.Tensor, kin: torch.Tensor) -> torch.Tensor:
        f_img = self.perception((images - self.mean) / self.std)
        return self.prediction(f_img, action, kin)

    def set_memory_format(self, name: str) -> TrajectoryModel:
        """Run the encoder (weights and input) ``contiguous`` or ``channels_last`` (``MEMORY_FORMATS``)."""
        if name not in MEMORY_FORMATS:
            raise UserError(f"train.memory_format={name}: choose from {', '.join(MEMORY_FORMATS)} or auto")
        fmt = MEMORY_FORMATS[name]
        self.perception.encoder.to(memory_format=fmt)
        self.perception.memory_format = fmt
        return self


def count_parameters(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def parameter_counts(model: TrajectoryModel) -> dict[str, int]:
    """Encoder (ResNet + projection), camera fusion, prediction module and total, in parameters."""
    p = model.perception
    fusion = count_parameters(p) - count_parameters(p.encoder) - count_parameters(p.project)
    return {
        "encoder": count_parameters(p.encoder) + count_parameters(p.project),
        "camera_fusion": fusion,
        "prediction": count_parameters(model.prediction),
        "total": count_parameters(model),
    }
