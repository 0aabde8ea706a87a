"""Saving and loading our checkpoints safely: ``torch.load(weights_only=True)`` and nothing else.

A checkpoint is a pickle, and unpickling runs whatever the file asks for; a shared cluster folder is not a
trusted place. So every load goes through torch's restricted unpickler, allowing only tensors, containers
and the numpy pieces the training checkpoint's RNG state needs, and a file that is not one of ours (a foreign
pickle, another program's checkpoint, a truncated file) is refused with one line naming it.
"""

from __future__ import annotations

import pickle
import re
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
import torch

from e2e_scale.errors import UserError
from e2e_scale.model.network import ModelSpec, TrajectoryModel

MODEL_FILE = "model.pt"
#: the top-level keys of a published run's model file and of the loop's resume checkpoint
MODEL_KEYS = ("model", "spec", "meta")
RESUME_KEYS = ("model", "optimizer", "scheduler", "rng", "step", "total_steps", "batch_size")
_SPEC_TUPLES = ("cameras", "distance_bins_m", "kin_scale")


def safe_globals() -> list:
    """What the resume checkpoint needs beyond tensors and containers: ``np.random.get_state()``'s array."""
    try:
        reconstruct = np._core.multiarray._reconstruct  # numpy >= 2
    except AttributeError:  # numpy 1.x
        reconstruct = np.core.multiarray._reconstruct
    return [reconstruct, np.ndarray, np.dtype, type(np.dtype(np.uint32))]


def load_safely(path: Path | str, keys: tuple[str, ...], device: torch.device | str = "cpu") -> dict:
    """The dict a checkpoint holds, through the restricted unpickler; UserError for anything else."""
    path = Path(path)
    hint = "refusing to load it; point at an e2e-scale train artifact or delete the file"
    try:
        with torch.serialization.safe_globals(safe_globals()):
            state = torch.load(path, map_location=device, weights_only=True)
    except FileNotFoundError:
        raise UserError(f"{path}: no such checkpoint; build it with `e2e-scale train`") from None
    except pickle.UnpicklingError as err:
        found = re.search(r"GLOBAL ([\w.]+)", str(err))
        what = f"it asks for {found.group(1)}" if found else "it is not a plain weights file"
        raise UserError(f"{path}: not an e2e-scale checkpoint ({what}); {hint}") from None
    except (RuntimeError, EOFError, OSError, ValueError) as err:
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise UserError(f"{path}: not a readable checkpoint ({first[:120]}); {hint}") from None
    missing = [k for k in keys if not isinstance(state, dict) or k not in state]
    if missing:
        raise UserError(f"{path}: not an e2e-scale checkpoint (no {', '.join(missing)}); {hint}")
    return state


def save_model(path: Path, model: TrajectoryModel, meta: dict[str, Any]) -> None:
    """A published run's weights, the network's shape and the run's metadata (plain types only)."""
    torch.save({"model": model.state_dict(), "spec": asdict(model.spec), "meta": meta}, path)


def load_trained(path: Path | str, device: torch.device | str = "cpu") -> tuple[TrajectoryModel, dict]:
    """A published run's model (eval mode) and its metadata; ``path`` is the run's folder or its file."""
    path = Path(path)
    file = path / MODEL_FILE if path.is_dir() else path
    state = load_safely(file, MODEL_KEYS, device)
    spec = dict(state["spec"])
    for k in _SPEC_TUPLES:
        if k in spec:
            spec[k] = tuple(spec[k])
    try:
        model = TrajectoryModel(ModelSpec(**spec))
        model.load_state_dict(state["model"])
    except (TypeError, RuntimeError) as err:
        first = str(err).strip().splitlines()[0]
        raise UserError(f"{file}: weights do not fit their model spec ({first[:120]}); retrain it") from None
    return model.eval(), dict(state["meta"])


def load_resume(path: Path | str, device: torch.device | str = "cpu") -> dict:
    """The training loop's resume checkpoint (model, optimiser, scheduler, RNG states, step)."""
    return load_safely(path, RESUME_KEYS, device)
