"""Training schedules (paper §5.1, appendix "Hyperparameters"): epochs per rung, LR scaling, cosine.

The linearly decreasing schedule trains a rung of ``2^k`` hours for ``m (1 + ℓ - k)`` epochs, ``ℓ`` the
exponent of the ladder's largest rung; ``k`` may be negative (the demo ladder starts at 0.125 h) and need
not be an integer of the paper's ladder, only ``ℓ - k`` must be a whole number of doublings.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from e2e_scale.errors import UserError

SCHEDULES = ("constant_epochs", "constant_compute", "linear_decreasing")


def linear_epochs(rung_hours: float, max_hours: float, base_epochs: float) -> float:
    """``m (1 + ℓ - k)`` with ``k = log2(rung_hours)``, ``ℓ = log2(max_hours)``."""
    if not 0 < rung_hours <= max_hours:
        raise UserError(f"rung of {rung_hours:g} h is not on a ladder up to {max_hours:g} h")
    steps = math.log2(max_hours) - math.log2(rung_hours)
    if abs(steps - round(steps)) > 1e-9:
        raise UserError(f"rung of {rung_hours:g} h is not the ladder's {max_hours:g} h over a power of two")
    return base_epochs * (1 + round(steps))


def scaled_lr(effective_batch: int, base_lr: float = 1e-3, base_batch: int = 1024) -> float:
    """``lr = base_lr × effective_batch / base_batch`` (0.001 at 1024 in the paper)."""
    return base_lr * effective_batch / base_batch


def cosine_factor(step: int, total_steps: int, warmup_steps: int = 0) -> float:
    """Cosine annealing from 1 at step 0 to exactly 0 at ``total_steps`` (η_min = 0).

    ``warmup_steps`` > 0 ramps the factor linearly up over the first steps (step i: (i + 1) / warmup of the
    cosine): Adam's first updates move every weight by ~lr whatever its gradient, which from scratch can
    park a small-batch run on a plateau. 0 (the paper's) leaves the cosine alone.
    """
    if total_steps <= 0:
        return 0.0
    t = min(max(step, 0), total_steps) / total_steps
    ramp = min(1.0, (max(step, 0) + 1) / warmup_steps) if warmup_steps > 0 else 1.0
    return ramp * 0.5 * (1.0 + math.cos(math.pi * t))


def compute_plan(
    sizes_h: list[float],
    frames_per_hour: float,
    base_epochs: float,
    samples_per_s: float,
    gpus: int,
    constant_epochs: float | None = None,
    constant_compute_samples: float | None = None,
) -> pd.DataFrame:
    """Sample-steps and GPU-hours of every rung under the three schedules (one row per rung and schedule).

    Defaults follow the paper's Figure 3: constant epochs = the smallest rung's linear-schedule epochs,
    constant compute = the largest rung's linear-schedule sample-steps for every rung.
    """
    if samples_per_s <= 0 or gpus < 1 or frames_per_hour <= 0:
        raise UserError("plan: need plan.samples_per_s > 0, plan.gpus >= 1 and plan.frames_per_hour > 0")
    top = max(sizes_h)
    lin = {h: linear_epochs(h, top, base_epochs) for h in sizes_h}
    e_const = float(constant_epochs) if constant_epochs else lin[min(sizes_h)]
    c_const = (
        float(constant_compute_samples) if constant_compute_samples else lin[top] * top * frames_per_hour
    )
    rows = []
    for h in sizes_h:
        n = h * frames_per_hour
        for sched, samples in (
            ("constant_epochs", e_const * n),
            ("constant_compute", c_const),
            ("linear_decreasing", lin[h] * n),
        ):
            rows.append(
                {
                    "hours": h,
                    "schedule": sched,
                    "samples": n,
                    "epochs": samples / n,
                    "sample_steps": samples,
                    "gpu_hours": samples / samples_per_s / 3600.0,
                    "wall_hours": samples / samples_per_s / 3600.0 / gpus,
                }
            )
    return pd.DataFrame(rows)


def steps_per_epoch(n_samples: int, batch: int) -> int:
    """Batches per epoch; the last one is filled up from the epoch's start so every batch is full."""
    return int(np.ceil(n_samples / batch)) if n_samples else 0
