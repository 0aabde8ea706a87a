"""Importers of public datasets into the log format: one module and one config node per format.

``format=<name>`` picks a node of the Hydra group ``format`` (:data:`FORMATS` registers each in Hydra's
ConfigStore, as ``sim/backends.py``'s ``SIMS`` registers the closed-loop simulators); ``source=<dir>`` names
the dataset folder. The import stage (``stages/importer.py``) converts it through
:mod:`e2e_scale.importers.writer`; every later stage reads the import artifact when ``format`` is not
``native``. Heavy readers (commonroad-io, av2) are
imported inside the formats' methods, so choosing a format costs nothing until it runs.
"""

from __future__ import annotations

from typing import Any

from omegaconf import DictConfig, OmegaConf

from e2e_scale.errors import UserError
from e2e_scale.plugins import Group

NATIVE = "native"

#: every import format: this package's modules (each names its dataclass ``FORMAT``), then the modules other
#: packages declare under the entry-point group ``e2e_scale.formats``
FORMATS = Group(
    config_group="format",
    entry_points="e2e_scale.formats",
    attribute="FORMAT",
    modules=[
        f"e2e_scale.importers.{m}" for m in ("native", "gnss", "commonroad", "av2", "nuscenes", "trajdata")
    ],
    what="import format",
)
GROUP = FORMATS.config_group


def format_name(cfg: DictConfig) -> str:
    """The name of the composed ``format`` node (``native`` when the config has none)."""
    node = cfg.get("format")
    if node is None:
        return NATIVE
    if not OmegaConf.is_config(node) or "name" not in node:
        raise UserError(
            f"format={node}: the format is a config group; choose it with format=<name> ({options()})"
        )
    return str(node.name)


def imports(cfg: DictConfig) -> bool:
    """Whether ``cfg`` reads ``source=`` through an importer (a format other than native)."""
    return bool(cfg.get("source")) and format_name(cfg) != NATIVE


def options() -> str:
    return FORMATS.choices()


def format_of(cfg: DictConfig) -> Any:
    """The format object of ``cfg.format`` (its node instantiated), its settings checked."""
    format_name(cfg)
    from hydra.utils import instantiate

    try:
        fmt = instantiate(cfg.format, _convert_="all")
    except Exception as err:  # an unknown _target_ or a field the class does not take
        raise UserError(f"format: cannot build importer {cfg.format.get('_target_')}: {err}") from None
    check = getattr(fmt, "check", None)
    if check is not None:
        check()
    return fmt
