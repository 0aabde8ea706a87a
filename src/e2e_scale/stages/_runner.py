"""What every stage does around its build: logging, the artifact store, and one-line user errors."""

from __future__ import annotations

import logging
import sys
from collections.abc import Callable
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

from e2e_scale.errors import UserError
from e2e_scale.stages.registry import artifact_for, current_overrides
from e2e_scale.store import Artifact, BuildResult, publish

log = logging.getLogger("e2e_scale")

#: build(cfg, artifact, out_dir) -> BuildResult
Build = Callable[[DictConfig, Artifact, Path], BuildResult]


def task_overrides() -> list[str]:
    """The user's command-line overrides, so error messages can repeat them."""
    return current_overrides()


def run_stage(cfg: DictConfig, stage: str, build: Build) -> Path:
    """Resolve this stage's artifact from the config, build it unless finished, and publish it."""
    artifact = artifact_for(stage, cfg, task_overrides())
    resolved = OmegaConf.to_yaml(cfg, resolve=True)
    return publish(artifact, resolved, lambda tmp: build(cfg, artifact, tmp), force=bool(cfg.force))


def user_errors_as_one_line(stage: str, fn: Callable[[], object]) -> object:
    """Run ``fn``; a UserError becomes one line on stderr and exit status 1, never a traceback."""
    try:
        return fn()
    except UserError as err:
        logging.getLogger("e2e_scale").debug("user error", exc_info=True)
        sys.stderr.write(f"e2e-scale {stage}: error: {err}\n")
        sys.stderr.flush()
        raise SystemExit(1) from None
    except KeyboardInterrupt:
        sys.stderr.write(f"e2e-scale {stage}: interrupted; no artifact was published\n")
        raise SystemExit(130) from None
