"""`e2e-scale <stage> [hydra overrides]`: pick the stage's Hydra app by the first argument.

Each stage keeps every Hydra feature (`-m`, `--cfg job`, `--help`, launchers) because its own
`@hydra.main` function reads the remaining arguments.
"""

from __future__ import annotations

import contextlib
import sys
from typing import TYPE_CHECKING

from e2e_scale import __version__
from e2e_scale.errors import EXIT_UNKNOWN
from e2e_scale.stages import registry

if TYPE_CHECKING:
    from e2e_scale.plugins import Group

USAGE = "usage: e2e-scale <stage> [hydra overrides]   (e2e-scale <stage> --help for its config)"


def stage_list() -> str:
    """The stages (each writes an artifact), then the commands (they run or show stages), a line each."""
    entries = registry.entries()
    width = max(len(name) for name in entries)

    def rows(kind: dict) -> str:
        return "\n".join(f"  {name:<{width}}  {e.help}" for name, e in kind.items())

    return f"stages:\n{rows(registry.stages())}\n\ncommands:\n{rows(registry.commands())}"


def plugin_list() -> str:
    """Every option of the plug-in groups with its line, as ``--help`` shows them."""
    blocks = []
    for group_name, group in plugin_groups().items():
        lines = group.help_lines()
        width = max(len(name) for name, _ in lines)
        rows = "\n".join(f"  {name:<{width}}  {line}" for name, line in lines)
        blocks.append(f"{group.what}s ({group_name}=<name>):\n{rows}")
    return "\n\n".join(blocks)


def _natural_key(name: str) -> tuple[float, str]:
    """Sort '0.5h' before '16h' before '512h'; other names alphabetically."""
    try:
        return float(name.rstrip("h")), name
    except ValueError:
        return float("inf"), name


def plugin_groups() -> dict[str, Group]:
    """The config groups whose options are plug-ins, by group name (``format``, ``closed_loop/sim``)."""
    from e2e_scale.importers import FORMATS
    from e2e_scale.sim.backends import SIMS

    return {g.config_group: g for g in (FORMATS, SIMS)}


def format_aliases(args: list[str]) -> list[str]:
    """``group=<name>:<value>`` as ``group=<name> <group>.<field>=<value>`` for a plug-in that declares the
    field (``format=trajdata:<dataset>``: ``format.dataset``): Hydra maps ``group=option`` to a config node
    and cannot take a colon, so it is rewritten before Hydra composes (the key is then the same whichever
    spelling was typed)."""
    groups = plugin_groups()
    out = []
    for arg in args:
        key, sep, value = arg.partition("=")
        name, colon, rest = value.partition(":")
        group = groups.get(key.lstrip("+"))
        shorthand = group.shorthand_of(name) if group is not None and sep and colon and rest else None
        if shorthand:
            out += [f"{key}={name}", f"{key.lstrip('+').replace('/', '.')}.{shorthand}={rest}"]
        else:
            out.append(arg)
    return out


def unknown_group_option(args: list[str]) -> str | None:
    """One line for ``group=option`` naming a config file that does not exist (Hydra's says it in many)."""
    from hydra.core.config_store import ConfigStore

    from e2e_scale.config import CONFIG_DIR

    for arg in args:
        group, sep, value = arg.partition("=")
        folder = CONFIG_DIR / group
        if not sep or "." in group or "(" in value or group.lstrip("+~").startswith("hydra"):
            continue  # not a group, a sweep function (choice, range, glob) or Hydra's own: Hydra checks it
        names = {p.stem for p in folder.glob("*.yaml")} if folder.is_dir() else set()
        with contextlib.suppress(OSError):  # structured nodes (format, closed_loop/sim): ConfigStore
            names |= {n.removesuffix(".yaml") for n in ConfigStore.instance().list(group)}
        if not names:
            continue
        for option in value.split(","):  # a multirun sweep: dataset=16h,32h
            if option and option != "null" and option not in names:
                options = ", ".join(sorted(names, key=_natural_key))
                return f"unknown {group}={option}; choose one of: {options}"
    return None


def unknown_config_key(args: list[str]) -> str | None:
    """One line for ``a.b=value`` naming a key the schema lacks (Hydra's says it in six, with a hint to +)."""
    import dataclasses

    from hydra.core.config_store import ConfigStore
    from omegaconf import DictConfig, OmegaConf

    from e2e_scale.config import CONFIG_DIR, Config

    root = OmegaConf.structured(Config)
    store = ConfigStore.instance()
    for arg in args:
        key, sep, _ = arg.partition("=")
        if not sep or not key or key.startswith(("+", "~", "-", "hydra")) or "@" in key:
            continue  # appends, deletions, flags and Hydra's own keys: Hydra checks them
        if (CONFIG_DIR / key).is_dir() or key in store.repo:
            continue  # a config group (backbone=rn50): unknown_group_option checks it
        node: object = root
        parts = key.split(".")
        for depth, part in enumerate(parts):
            if not (isinstance(node, DictConfig) and dataclasses.is_dataclass(OmegaConf.get_type(node))):
                break  # a free-form node (format, a dict): its keys are the option's own
            if part not in node:
                parent = ".".join(parts[:depth])
                keys = ", ".join(sorted(str(k) for k in node))
                where = f"'{parent}'" if parent else "the config"
                return f"unknown key {key}: {where} has no '{part}'; its keys: {keys}"
            node = node._get_node(part)
    return None


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if not args or args[0] in ("-h", "--help", "help"):
        sys.stdout.write(f"e2e-scale {__version__}: data scaling laws for end-to-end driving\n{USAGE}\n\n")
        sys.stdout.write(f"{stage_list()}\n\n{plugin_list()}\n")
        return 0
    if args[0] == "--version":
        sys.stdout.write(f"e2e-scale {__version__}\n")
        return 0
    stage, rest = args[0], format_aliases(args[1:])
    spec = registry.entry(stage)
    if spec is None:
        sys.stderr.write(f"e2e-scale: unknown stage '{stage}'\n{USAGE}\n\n{stage_list()}\n")
        return EXIT_UNKNOWN
    argv = spec.prepare_argv(rest)  # a stage's short forms (fit-laws' input=) become their config keys
    unknown = unknown_group_option(rest) or unknown_config_key(argv)
    if unknown:
        sys.stderr.write(f"e2e-scale {stage}: {unknown}\n")
        return EXIT_UNKNOWN
    from e2e_scale.stages._runner import hydra_app

    sys.argv = [f"e2e-scale {stage}", *argv]
    try:
        hydra_app(spec)()
    except SystemExit as exc:
        return exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
