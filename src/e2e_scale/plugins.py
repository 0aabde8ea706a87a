"""Plug-ins whose settings are a config group: import formats (``format=``) and closed-loop simulators
(``closed_loop/sim=``), this package's and those other packages declare as entry points.

A plug-in is one module with a settings dataclass (its fields are the settings, its ``name`` default the
option, its ``_target_`` the class Hydra builds) and one module-level line naming it (``FORMAT = MyFormat``,
``SIM = MySim``). A :class:`Group` lists this package's modules once and adds the modules of the entry-point
group (``[project.entry-points."e2e_scale.formats"]`` ``my-format = "my_pkg.my_format"``); it registers every
node in Hydra's ConfigStore, and the CLI's ``--help``, the unknown-option messages and the comments of the
composed config take the names from it. Stages come in the same way (``e2e_scale.stages``,
:mod:`e2e_scale.stages.registry`).
"""

from __future__ import annotations

import dataclasses
import importlib
import logging
from dataclasses import dataclass, field
from functools import cache
from importlib import metadata

from hydra.core.config_store import ConfigStore

log = logging.getLogger(__name__)


@cache
def _entry_points() -> metadata.EntryPoints:
    """Every installed entry point, read once per process (one scan of the installed distributions)."""
    return metadata.entry_points()


def entry_point_targets(group: str) -> list[str]:
    """The ``module`` or ``module:attribute`` every installed package declares under ``group``."""
    return [ep.value for ep in _entry_points().select(group=group)]


def option_name(node: type) -> str:
    """The option a settings dataclass is offered as: the default of its ``name`` field."""
    fields = {f.name: f for f in dataclasses.fields(node)} if dataclasses.is_dataclass(node) else {}
    if "name" not in fields or not isinstance(fields["name"].default, str) or not fields["name"].default:
        raise TypeError(
            f"{node.__module__}.{node.__qualname__}: a plug-in dataclass needs a `name: str` default"
        )
    return fields["name"].default


def summary_line(node: type) -> str:
    """The first line of the node's docstring (its line in ``--help``)."""
    doc = (node.__doc__ or "").strip()
    return doc.splitlines()[0].strip().replace("``", "") if doc else ""


@dataclass
class Group:
    """One kind of plug-in: a Hydra config group whose options are settings dataclasses."""

    config_group: str  # Hydra's group: format, closed_loop/sim
    entry_points: str  # the entry-point group other packages add options through
    attribute: str  # the module-level name of a plug-in module's dataclass: FORMAT, SIM
    modules: list[str]  # this package's plug-in modules, in the order --help lists them
    what: str  # what an option is, for messages: "import format", "closed-loop simulator"
    _nodes: dict[str, type] = field(default_factory=dict, repr=False)
    _loaded: dict[str, str] = field(default_factory=dict, repr=False)  # target -> option name
    _scanned: bool = field(default=False, repr=False)

    def _load(self, target: str) -> str:
        module, _, attribute = target.partition(":")
        loaded = importlib.import_module(module.strip())
        node = getattr(loaded, (attribute or self.attribute).strip(), None)
        if node is None:
            raise TypeError(f"{module}: a {self.what} module names its dataclass as `{self.attribute} = ...`")
        name = option_name(node)
        ConfigStore.instance().store(group=self.config_group, name=name, node=node)
        self._nodes[name] = node
        self._loaded[target] = name
        return name

    def nodes(self) -> dict[str, type]:
        """Every option's dataclass by name: this package's, then the entry points' (loaded once)."""
        if not self._scanned:
            self._scanned = True
            self.modules.extend(t for t in entry_point_targets(self.entry_points) if t not in self.modules)
        for target in self.modules:
            if target not in self._loaded:
                self._load(target)
        return {self._loaded[t]: self._nodes[self._loaded[t]] for t in self.modules}

    def names(self) -> list[str]:
        return list(self.nodes())

    def choices(self, sep: str = ", ") -> str:
        """The options as one string, for messages (``native, gnss, ...``)."""
        return sep.join(self.names())

    def register(self, target: str) -> str:
        """Add a plug-in module (what an entry point does, for a test or a notebook); its option name."""
        if target not in self.modules:
            self.modules.append(target)
        self.nodes()
        return self._loaded[target]

    def unregister(self, target: str) -> None:
        """Remove a module added with :meth:`register` (its ConfigStore entry too)."""
        name = self._loaded.pop(target, None)
        if target in self.modules:
            self.modules.remove(target)
        if name is not None:
            self._nodes.pop(name, None)
            group = ConfigStore.instance().repo
            for part in self.config_group.split("/"):
                group = group.get(part, {})
            group.pop(f"{name}.yaml", None)

    def shorthand_of(self, name: str) -> str | None:
        """The field ``group=<name>:<value>`` sets (a dataclass's ``shorthand`` ClassVar), if it has one."""
        node = self.nodes().get(name)
        return getattr(node, "shorthand", None) if node is not None else None

    def help_lines(self) -> list[tuple[str, str]]:
        """(option, its docstring's first line) of every option, for ``--help``."""
        return [(name, summary_line(node)) for name, node in self.nodes().items()]
