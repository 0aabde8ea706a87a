"""The stages of e2e-scale and the artifact each writes for a composed config.

Adding a stage: write ``stages/<name>.py`` with a :class:`~e2e_scale.stages.contract.Stage` subclass and a
module-level ``STAGE``, and name the module in :data:`STAGE_MODULES`. A stage in another package registers
with one entry point instead (``[project.entry-points."e2e_scale.stages"]`` ``name = "module"``). Its
primary config (``defaults: [common, _self_]`` and ``stage: <name>``) is made here, in Hydra's ConfigStore;
a stage that needs more ships ``<config_dir>/<name>.yaml`` (``Stage.config_dir``). Everything else (CLI,
key, study order, status, report, build commands) follows from the declaration.
"""

from __future__ import annotations

import contextlib
import importlib
import logging
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

from hydra.core.config_store import ConfigStore
from omegaconf import DictConfig

from e2e_scale.config import CONFIG_DIR
from e2e_scale.errors import UserError
from e2e_scale.plugins import entry_point_targets
from e2e_scale.stages.contract import Command, Entry, Reader, Stage
from e2e_scale.store import Artifact, artifact_key

log = logging.getLogger(__name__)

#: every stage module, in the order ``--help`` lists them (the study's order is derived from their inputs)
STAGE_MODULES: list[str] = [
    "e2e_scale.stages.generate",
    "e2e_scale.stages.importer",
    "e2e_scale.stages.convert_frames",
    "e2e_scale.stages.validate",
    "e2e_scale.stages.split",
    "e2e_scale.stages.label",
    "e2e_scale.stages.make_splits",
    "e2e_scale.stages.plan",
    "e2e_scale.stages.held_out_frames",
    "e2e_scale.stages.frame_cache",
    "e2e_scale.stages.train",
    "e2e_scale.stages.evaluate",
    "e2e_scale.stages.train_evaluate",
    "e2e_scale.stages.fit_laws",
    "e2e_scale.stages.plan_data",
    "e2e_scale.stages.closed_loop",
    "e2e_scale.report.stage",
    "e2e_scale.stages.pipeline",
    "e2e_scale.stages.status",
]

#: entry-point group through which other packages add stages
ENTRY_POINTS = "e2e_scale.stages"

_ENTRIES: dict[str, Entry] = {}
_LOADED: dict[str, str] = {}  # module -> the name of the stage or command it declares


def register(module: str) -> Entry:
    """Import ``module`` and add its ``STAGE`` or ``COMMAND`` (idempotent): the one line a new stage needs."""
    loaded = importlib.import_module(module)
    stage = getattr(loaded, "STAGE", None) or getattr(loaded, "COMMAND", None)
    if not isinstance(stage, Stage | Command):
        raise TypeError(f"{module} declares neither STAGE (a Stage) nor COMMAND (a Command)")
    if module not in STAGE_MODULES:
        STAGE_MODULES.append(module)
    _ENTRIES[stage.name] = stage
    _LOADED[module] = stage.name
    _ARTIFACTS.clear()
    store_primary_config(stage)
    return stage


def primary_config(stage: Entry) -> dict[str, Any]:
    """What every stage's primary config holds: the shared ``common`` config and the stage's name."""
    return {"defaults": ["common", "_self_"], "stage": stage.name}


def store_primary_config(stage: Entry) -> None:
    """Offer the stage's primary config to Hydra (``compose(<name>)``, the stage's app) from the ConfigStore,
    unless the stage ships a YAML file of that name in its own config folder."""
    folder = CONFIG_DIR if stage.config_dir is None else Path(stage.config_dir)
    if not (folder / f"{stage.config_name}.yaml").is_file():
        ConfigStore.instance().store(name=stage.config_name, node=primary_config(stage))


def unregister(module: str) -> None:
    """Remove a registered stage module (a test that registers a toy stage undoes it)."""
    name = _LOADED.pop(module, None)
    if name is not None:
        stage = _ENTRIES.pop(name, None)
        if stage is not None:
            ConfigStore.instance().repo.pop(f"{stage.config_name}.yaml", None)  # its generated primary
    if module in STAGE_MODULES:
        STAGE_MODULES.remove(module)
    _ARTIFACTS.clear()


def _plugin_modules() -> list[str]:
    """Stage modules other installed packages declare as entry points (read once per process)."""
    global _PLUGINS
    if _PLUGINS is None:
        _PLUGINS = entry_point_targets(ENTRY_POINTS)
        STAGE_MODULES.extend(m for m in _PLUGINS if m not in STAGE_MODULES)
    return _PLUGINS


_PLUGINS: list[str] | None = None


def entries() -> dict[str, Entry]:
    """Every registered stage and command by name, in registration order (this package's, then entry
    points'): what the command line offers."""
    _plugin_modules()
    for module in list(STAGE_MODULES):
        if module not in _LOADED:
            register(module)
    return {_LOADED[m]: _ENTRIES[_LOADED[m]] for m in STAGE_MODULES}


def stages() -> dict[str, Stage]:
    """Every registered stage (an entry that writes an artifact) by name, in registration order."""
    return {n: e for n, e in entries().items() if isinstance(e, Stage)}


def commands() -> dict[str, Command]:
    """Every registered command (``pipeline``, ``status``, ``train-evaluate``, ...) by name."""
    return {n: e for n, e in entries().items() if isinstance(e, Command)}


def get(name: str) -> Stage:
    found = stages().get(name)
    if found is None:
        what = "a command, not a stage: it writes no artifact" if name in commands() else "unknown stage"
        raise UserError(f"{what} '{name}'; stages: {', '.join(stages())}")
    return found


def entry(name: str) -> Entry | None:
    """The stage or command called ``name`` (None: no such entry)."""
    return entries().get(name)


def check_all(stage: str, cfg: DictConfig) -> None:
    """The start-up checks (:meth:`Entry.check`) of ``stage`` and then of every stage upstream of it for
    ``cfg``, each once, nearest first: a bad setting of the stage or of an input fails in one line (the
    stage's own first) before ``stage`` does any work. A command checks its own settings only."""
    found = entry(stage)
    if isinstance(found, Command):
        found.check(cfg)
        return
    seen, queue = set(), [stage]
    while queue:
        name = queue.pop(0)
        if name in seen:
            continue
        seen.add(name)
        spec = get(name)
        spec.check(cfg)
        queue.extend(spec.upstream(cfg))


def current_overrides() -> list[str]:
    """The user's command-line overrides when running under Hydra (to repeat them in build commands)."""
    from hydra.core.hydra_config import HydraConfig

    try:
        return list(HydraConfig.get().overrides.task)
    except ValueError:  # not under Hydra: a direct call from Python
        return []


def build_command(stage: str, overrides: Sequence[str]) -> str:
    """The command that builds ``stage`` for the same config the user composed."""
    kept = [o for o in overrides if not o.startswith(("force=", "hydra."))]
    return " ".join(["e2e-scale", stage, *kept])


#: what one command resolved (artifacts by stage, config digest and overrides; log folder fingerprints)
_ARTIFACTS: dict[tuple, Any] = {}
_BATCH_DEPTH = 0


@contextlib.contextmanager
def batch() -> Iterator[None]:
    """One command's worth of lookups (a stage's run, ``status``, ``study.find``): inside it each artifact
    is resolved once and each log folder fingerprinted once; outside, every lookup sees the disk afresh
    (a notebook or a test that edits a log folder between two commands gets the new key)."""
    global _BATCH_DEPTH
    _BATCH_DEPTH += 1
    try:
        yield
    finally:
        _BATCH_DEPTH -= 1
        if _BATCH_DEPTH == 0:
            _ARTIFACTS.clear()


def memoised(key: tuple, compute: Callable[[], Any]) -> Any:
    """``compute()`` once per :func:`batch` for ``key``; every time outside a batch."""
    if _BATCH_DEPTH == 0:
        return compute()
    if key not in _ARTIFACTS:
        _ARTIFACTS[key] = compute()
    return _ARTIFACTS[key]


def forget() -> None:
    """Drop what the current batch resolved (a test that swaps a stage's identity calls it)."""
    _ARTIFACTS.clear()


def artifact_for(stage: str, cfg: DictConfig, overrides: Sequence[str] = ()) -> Artifact:
    """The artifact ``stage`` writes for the composed config, with its upstream artifacts resolved.

    Memoised within a :func:`batch`: a study resolves each artifact once, however many consumers ask.
    Stages whose identity depends on which artifacts exist (``volatile``) are resolved afresh every time.
    """
    spec = get(stage)
    if spec.volatile or _BATCH_DEPTH == 0:
        return _resolve(spec, cfg, overrides)
    # keyed by the config object, held in the memo so its id is not reused within the batch: a study passes
    # the same config objects (the grid's runs) to every lookup, and hashing a whole config costs more than
    # the identity itself
    memo = ("artifact", stage, id(cfg), tuple(overrides))
    return memoised(memo, lambda: (cfg, _resolve(spec, cfg, overrides)))[1]


def _resolve(spec: Stage, cfg: DictConfig, overrides: Sequence[str]) -> Artifact:
    stage = spec.name
    name, subset = spec.identity(cfg)
    inputs = {up: artifact_for(up, cfg, overrides) for up in spec.upstream(cfg)}
    return Artifact(
        stage=stage,
        name=str(name),
        key=artifact_key(stage, spec.schema_version, subset, inputs),
        root=Path(cfg.paths.root),
        inputs=inputs,
        build_command=build_command(stage, overrides),
    )


def read(stage: str, cfg: DictConfig, overrides: Sequence[str] = ()) -> Reader:
    """The reader of ``stage``'s finished artifact for ``cfg``; a missing one names its build command."""
    return get(stage).reader(artifact_for(stage, cfg, overrides))


def reader_of(artifact: Artifact) -> Reader:
    """The reader of an artifact already resolved (e.g. one run of the study's grid)."""
    return get(artifact.stage).reader(artifact)
