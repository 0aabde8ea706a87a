"""Importers of public datasets into the log format: one module and one config node per format.

``format=<name>`` picks a node of the Hydra group ``format`` (registered here in Hydra's ConfigStore, as
``sim/backends.py`` registers the closed-loop simulators); ``source=<dir>`` names the dataset folder. The
import stage (``stages/importer.py``) converts it through :mod:`e2e_scale.importers.writer`; every later
stage reads the import artifact when ``format`` is not ``native``. Heavy readers (commonroad-io, av2) are
imported inside the formats' methods, so choosing a format costs nothing until it runs.
"""

from __future__ import annotations

from typing import Any

from hydra.core.config_store import ConfigStore
from omegaconf import DictConfig, OmegaConf

from e2e_scale.errors import UserError
from e2e_scale.importers import trajdata as trajdata_format
from e2e_scale.importers.av2 import Av2Format
from e2e_scale.importers.commonroad import CommonRoadFormat
from e2e_scale.importers.gnss import GnssFormat
from e2e_scale.importers.native import NativeFormat
from e2e_scale.importers.nuscenes import NuScenesFormat

GROUP = "format"
NATIVE = "native"


def register(name: str, node: type) -> None:
    """Offer ``node`` (a format dataclass) as ``format=<name>``."""
    ConfigStore.instance().store(group=GROUP, name=name, node=node)


register(NATIVE, NativeFormat)
register("trajdata", trajdata_format.TrajdataFormat)  # format=trajdata:<name> works too (cli.py)
register("gnss", GnssFormat)
register("commonroad", CommonRoadFormat)
register("av2", Av2Format)
register("nuscenes", NuScenesFormat)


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
    return ", ".join(sorted(n.removesuffix(".yaml") for n in ConfigStore.instance().list(GROUP)))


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
