"""What the model sees, from the composed config: shared by train, evaluate, closed-loop and the cache."""

from __future__ import annotations

from omegaconf import DictConfig

from e2e_scale.errors import UserError


def train_image_size(cfg: DictConfig) -> list[int] | None:
    """[width, height] the model sees, or None for the frames' own size."""
    w, h = cfg.train.image_width, cfg.train.image_height
    if (w is None) != (h is None):
        raise UserError("train.image_width and train.image_height: give both or neither")
    return None if w is None else [int(w), int(h)]
