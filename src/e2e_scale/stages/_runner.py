"""What every stage does around its build: the Hydra app, the artifact store, and one-line user errors."""

from __future__ import annotations

import logging
import resource
import sys
from abc import abstractmethod
from collections.abc import Callable
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

from e2e_scale.config import CONFIG_DIR
from e2e_scale.errors import EXIT_NOT_BUILT, EXIT_USER_ERROR, MissingArtifactError, UserError
from e2e_scale.stages.contract import Build, Entry, Reader, Stage
from e2e_scale.stages.registry import artifact_for, batch, check_all, current_overrides, reader_of
from e2e_scale.store import BuildResult, publish

log = logging.getLogger("e2e_scale")


def task_overrides() -> list[str]:
    """The user's command-line overrides, so error messages can repeat them."""
    return current_overrides()


def cpu_seconds() -> float:
    """CPU time of this process and its finished children [s]: a step's cost however loaded the machine."""
    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def refuse_pose_only(stage: str, cfg: DictConfig) -> None:
    """A stage that needs camera frames refuses a pose-only log (once validated) in one line naming them."""
    validated = artifact_for("validate", cfg, task_overrides())
    if validated.complete:
        reader_of(validated).camera_source(stage, list(cfg.cameras.views))


class FramesStage(Stage):
    """A stage that needs camera frames (train, evaluate, closed-loop): its start-up check refuses a
    pose-only log, once validated, in one line naming the cameras; ``run`` checks, then builds."""

    def check(self, cfg: DictConfig) -> None:
        refuse_pose_only(self.name, cfg)

    def run(self, cfg: DictConfig) -> Path:
        self.check(cfg)
        return self.build_run(cfg)

    @abstractmethod
    def build_run(self, cfg: DictConfig) -> Path:
        """The stage's build through the store, after :meth:`check`."""


def run_stage(cfg: DictConfig, stage: str, build: Build) -> Reader:
    """Resolve this stage's artifact from the config, build it unless finished, publish it, and return its
    reader: the artifact resolved once, which for a volatile stage (keyed by which artifacts exist) is the
    one just published."""
    artifact = artifact_for(stage, cfg, task_overrides())
    resolved = OmegaConf.to_yaml(cfg, resolve=True)
    publish(artifact, resolved, lambda tmp: build(cfg, artifact, tmp), force=bool(cfg.force))
    return reader_of(artifact)


def run_on(cfg: DictConfig, stage: str, upstream: str, build: Callable[..., BuildResult]) -> Path:
    """Build ``stage`` from the finished artifact of ``upstream`` for the same config (evaluate and
    closed-loop on their train run): ``build(cfg, artifact, out, upstream_folder)``."""
    folder = artifact_for(upstream, cfg, task_overrides()).require()
    path = run_stage(cfg, stage, lambda c, art, tmp: build(c, art, tmp, folder)).path
    log.info("%s: %s", stage, path)
    return path


def user_errors_as_one_line(stage: str, fn: Callable[[], object]) -> object:
    """Run ``fn``; a UserError becomes one line on stderr and exit status 1 (3 when an input is not built
    yet: :class:`MissingArtifactError`), never a traceback."""
    try:
        return fn()
    except UserError as err:
        logging.getLogger("e2e_scale").debug("user error", exc_info=True)
        sys.stderr.write(f"e2e-scale {stage}: error: {err}\n")
        sys.stderr.flush()
        code = EXIT_NOT_BUILT if isinstance(err, MissingArtifactError) else EXIT_USER_ERROR
        raise SystemExit(code) from None
    except KeyboardInterrupt:
        sys.stderr.write(f"e2e-scale {stage}: interrupted; no artifact was published\n")
        raise SystemExit(130) from None


def hydra_app(stage: Entry) -> Callable[[], None]:
    """The stage's Hydra app: every Hydra flag works per stage. Its primary config composes ``common`` and
    sets ``stage`` (``registry.primary_config``, offered from Hydra's ConfigStore), unless the stage ships
    ``<config_dir>/<config_name>.yaml`` of its own.

    A stage that ships configs elsewhere (``Stage.config_dir``) gets this package's configs on the search
    path too, so its primary config composes ``common`` like every other stage's.
    """
    import hydra

    folder = str(CONFIG_DIR if stage.config_dir is None else Path(stage.config_dir).resolve())
    if stage.config_dir is not None and not any(a.startswith("hydra.searchpath") for a in sys.argv[1:]):
        sys.argv.append(f"hydra.searchpath=[file://{CONFIG_DIR}]")

    @hydra.main(config_path=folder, config_name=stage.config_name, version_base="1.3")
    def main(cfg: DictConfig) -> None:
        with batch():  # one command: each artifact resolved once
            user_errors_as_one_line(stage.name, lambda: (check_all(stage.name, cfg), stage.run(cfg)))

    return main
