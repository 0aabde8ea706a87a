"""The stage contract: what every stage module declares, and the reader through which others see its output.

A stage module defines one :class:`Stage` subclass and a module-level ``STAGE`` instance (a command that
writes no artifact: a :class:`Command` and ``COMMAND``), and is named once in
:data:`e2e_scale.stages.registry.STAGE_MODULES` (or declared by another package under the entry-point group
``e2e_scale.stages``). From the declaration alone the project derives the CLI entry (a Hydra app whose
primary config composes ``configs/common.yaml``), the artifact key, the study's order (``pipeline``,
``status``, ``report``, the sweep), and the one-line "build it with" command of a missing input. Another
stage reads the artifact only through the stage's :class:`Reader`, never through its file names or helpers.

Stage modules keep their heavy imports (torch, the simulator, figures) inside functions, so ``e2e-scale
--help`` and ``e2e-scale status`` import every declaration in well under a second.
"""

from __future__ import annotations

import json
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any, ClassVar

import pandas as pd
from omegaconf import DictConfig

from e2e_scale.config import to_container
from e2e_scale.store import MANIFEST, Artifact, BuildResult

#: scope of a stage: one artifact per study config, or one per run of the study's grid
STUDY, RUN = "study", "run"


@dataclass(frozen=True)
class Input:
    """An upstream stage this one reads.

    ``fan_in``: a study-scope stage reading every run of a run-scope stage (fit-laws reads each evaluate run);
    such inputs order the study but do not enter the key by themselves (the stage keys what it found).
    ``when``: the input applies only to configs where it returns true (validate reads generate unless
    ``source=`` names real logs).
    """

    stage: str
    fan_in: bool = False
    when: Callable[[DictConfig], bool] | None = None

    def applies(self, cfg: DictConfig) -> bool:
        return self.when is None or bool(self.when(cfg))


class Reader:
    """Typed access to one finished artifact. Subclasses add accessors (tables as DataFrames, paths)."""

    def __init__(self, artifact: Artifact) -> None:
        self.artifact = artifact
        self.path: Path = artifact.require()

    @cached_property
    def manifest(self) -> dict[str, Any]:
        return json.loads((self.path / MANIFEST).read_text())

    @property
    def summary(self) -> dict[str, Any]:
        return self.manifest.get("summary", {})

    @property
    def counts(self) -> dict[str, Any]:
        return self.manifest.get("counts", {})

    def report_table(self) -> pd.DataFrame:
        """What the study report shows of a stage without a section of its own: its headline figures."""
        flat = {k: v for k, v in self.summary.items() if isinstance(v, (str, int, float, bool))}
        return pd.DataFrame({"figure": list(flat), "value": [str(v) for v in flat.values()]})


class LogFolderReader(Reader):
    """An artifact that is a log folder in the log format (docs/data-format.md), the folder later stages
    read (:mod:`e2e_scale.stages._logsource`)."""

    @property
    def log_folder(self) -> Path:
        return self.path


class Entry(ABC):
    """What the command line offers, stage or command: a name, a help line, a Hydra app composing ``common``,
    start-up checks and short forms of the arguments."""

    name: ClassVar[str]
    help: ClassVar[str]
    #: folder of the entry's own configs (``<config_name>.yaml`` replaces the generated primary config; other
    #: files there are config groups it adds); None: this package's ``configs/`` alone
    config_dir: ClassVar[str | None] = None

    @property
    def config_name(self) -> str:
        """The primary config (``<config_dir>/<config_name>.yaml``) of the entry's Hydra app."""
        return self.name

    def check(self, cfg: DictConfig) -> None:
        """Start-up checks of the settings this entry owns for ``cfg``: a one-line UserError before any work.
        The CLI runs them, then those of every stage upstream of a stage
        (:func:`e2e_scale.stages.registry.check_all`), so nobody checks another's settings."""
        return None  # nothing of its own to check

    def prepare_argv(self, argv: list[str]) -> list[str]:
        """Command-line short forms (fit-laws' ``input=``), before Hydra parses them."""
        return argv


class Command(Entry):
    """A command that writes no artifact of its own (``pipeline``, ``status``, ``train-evaluate``): it runs
    stages or shows them. Not a step of the study, never an input, no key."""

    @abstractmethod
    def run(self, cfg: DictConfig) -> None:
        """Do the command's work for ``cfg``."""


class Stage(Entry):
    """One step of the study: its name, help line, identity, inputs, build and reader.

    Subclasses set the class attributes and implement :meth:`identity` and :meth:`run`; ``run`` resolves its
    inputs from its own config (``registry.read``), builds through the store
    (:func:`e2e_scale.stages._runner.run_stage`, which returns the artifact's reader) and returns its folder.
    """

    #: bump when the stage's output format changes: a new version gives every artifact a new key
    schema_version: ClassVar[int] = 1
    #: STUDY: one artifact per study config; RUN: one per rung x backbone x camera set x seed of the grid
    scope: ClassVar[str] = STUDY
    inputs: ClassVar[tuple[Input, ...]] = ()
    #: False for artifacts another stage builds when it needs them (the frame cache): not a study step
    study_step: ClassVar[bool] = True
    #: True where the identity depends on which artifacts exist (fit-laws, report): never memoised
    volatile: ClassVar[bool] = False
    #: True where the study stands without it (plan, closed-loop): the report says it is missing
    optional: ClassVar[bool] = False
    reader: ClassVar[type[Reader]] = Reader

    def upstream(self, cfg: DictConfig) -> list[str]:
        """The stages whose artifacts enter this one's key for ``cfg`` (fan-in inputs excluded)."""
        return [i.stage for i in self.inputs if not i.fan_in and i.applies(cfg)]

    @abstractmethod
    def identity(self, cfg: DictConfig) -> tuple[str, Any]:
        """(artifact name, the config subset that affects the output)."""

    def enabled(self, cfg: DictConfig) -> bool:
        """Whether the study of ``cfg`` runs this stage (``pipeline.<switch>``, ``source=``)."""
        return True

    @abstractmethod
    def run(self, cfg: DictConfig) -> Path | None:
        """Build (or find finished) this stage's artifact for ``cfg`` (one part of it with ``shard=``); its
        folder, or None where the stage had nothing to build (format=native: the logs are read in place)."""


def section(node: Any, exclude: Iterable[str] = ()) -> dict[str, Any]:
    """A config section as a plain dict without the keys that change only how fast a stage runs."""
    dropped = set(exclude)
    return {k: v for k, v in to_container(node).items() if k not in dropped}  # type: ignore[union-attr]


#: build(cfg, artifact, out_dir) -> BuildResult, what :func:`e2e_scale.stages._runner.run_stage` publishes
Build = Callable[[DictConfig, Artifact, Path], BuildResult]
