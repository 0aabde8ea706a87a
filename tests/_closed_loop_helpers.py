"""What the closed-loop tests share: an untrained checkpoint and a small closed-loop config."""

from __future__ import annotations

from dataclasses import asdict

import torch
from hydra import compose, initialize_config_dir

from e2e_scale.config import CONFIG_DIR
from e2e_scale.model.network import ModelSpec, TrajectoryModel


def checkpoint(tmp_path, backbone="rn18", cameras=("front",)):
    """An untrained model of the given backbone and cameras saved as ``model.pt`` in ``tmp_path``."""
    spec = ModelSpec(backbone=backbone, cameras=cameras, planner_width=32, token_dim=64, heads=2)
    torch.manual_seed(0)
    meta = {"dataset": "0.0625h", "hours": 0.0625, "backbone": backbone, "cameras": len(cameras), "seed": 0}
    state = {"model": TrajectoryModel(spec).state_dict(), "spec": asdict(spec), "meta": meta}
    torch.save(state, tmp_path / "model.pt")
    return tmp_path


def loop_cfg(tmp_path, *extra):
    """The closed-loop config of a short, one-instance drive on a small ring (profile=test)."""
    with initialize_config_dir(str(CONFIG_DIR), version_base="1.3"):
        return compose(
            "closed-loop",
            overrides=[
                "profile=test",
                f"paths.root={tmp_path}",
                "dataset=0.0625h",
                "train.device=cpu",
                "train.threads=1",
                "closed_loop.length_km=0.25",
                "closed_loop.instances=1",
                "closed_loop.ring_scale=0.3",
                "closed_loop.rollout_steps=6",
                "closed_loop.diagnosis.lookahead_s=[1.0]",
                "closed_loop.diagnosis.speed_factors=[1.0]",
                "closed_loop.diagnosis.probe_poses=3",
                *extra,
            ],
        )
