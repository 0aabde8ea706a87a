"""commonroad-io's XML reader without its redundant work per ``<state>``: the same objects, 2.2-2.4x sooner.

commonroad-io 2026.1's ``StateFactory.create_from_xml_node`` builds one of each of its twelve state classes
for every ``<state>`` element of a trajectory, fills them in turn until one's attributes are exactly the
element's children, and derives each child's property name with a regex on the way: most of a recorded
trajectory's read (``benchmarks/import.py``). Which class it returns depends only on the element's child
tags, so :func:`fast_states` asks the factory itself on the first element with a given tag sequence and,
for every later one, fills only the class it returned, with the factory's own ``_fill_state``; property
names are cached. tests/test_commonroad_compat.py compares every state read with and without it.
"""

from __future__ import annotations

import contextlib
import functools
import importlib.metadata
from collections.abc import Callable, Iterator
from typing import Any

#: commonroad-io versions whose StateFactory this was checked against; any other reads unpatched
CHECKED_VERSIONS = frozenset({"2026.1"})
PATCHED = ("create_from_xml_node", "_map_to_prop", "_map_to_xml_prop")


@functools.cache  # importlib.metadata scans the installed distributions: ~1 ms a call
def _installed_version() -> str | None:
    try:
        return importlib.metadata.version("commonroad-io")
    except importlib.metadata.PackageNotFoundError:
        return None


def _replaying(factory: type, original: Callable[..., Any]) -> Callable[..., Any]:
    """``create_from_xml_node`` that replays the factory's choice of state class per child-tag sequence."""
    from commonroad.common.reader import file_reader_xml

    specific = set(file_reader_xml.SpecificStateClasses)
    custom = file_reader_xml.CustomState
    chosen: dict[tuple[str, ...], tuple[type, list[str]]] = {}

    def create(cls: type, xml_node: Any, lanelet_network: Any = None, is_initial_state: bool = False) -> Any:
        if is_initial_state:  # once an obstacle, and matched by other rules: the factory's own
            return original(xml_node, lanelet_network, is_initial_state)
        tags = tuple(child.tag for child in xml_node)
        choice = chosen.get(tags)
        if choice is not None:
            state_class, attributes = choice
            state = state_class()
            filled = factory._fill_state(state, xml_node, attributes, lanelet_network)
            if filled or state_class is custom:  # the factory returns a custom state however filled
                return state
            return original(xml_node, lanelet_network, is_initial_state)  # cannot happen; exact regardless
        state = original(xml_node, lanelet_network, is_initial_state)
        # a tag twice could let the factory's earlier tries read what the chosen class does not
        if len(set(tags)) == len(tags):
            kind = type(state)
            if kind is custom:  # no specific class has exactly these attributes: filled from the tags
                chosen[tags] = (custom, list(tags))
            elif kind in specific:
                chosen[tags] = (kind, list(kind().attributes))
        return state

    return create


@contextlib.contextmanager
def fast_states() -> Iterator[None]:
    """While commonroad-io reads, its StateFactory replays its own choice of class (see the module)."""
    if _installed_version() not in CHECKED_VERSIONS:
        yield
        return
    from commonroad.common.reader import file_reader_xml

    factory = file_reader_xml.StateFactory

    saved = {name: factory.__dict__[name] for name in PATCHED}
    to_prop = functools.cache(saved["_map_to_prop"].__get__(None, factory))
    to_xml_prop = functools.cache(saved["_map_to_xml_prop"].__get__(None, factory))
    create = _replaying(factory, saved["create_from_xml_node"].__get__(None, factory))
    try:
        factory._map_to_prop = classmethod(lambda cls, prop: to_prop(prop))
        factory._map_to_xml_prop = classmethod(lambda cls, prop: to_xml_prop(prop))
        factory.create_from_xml_node = classmethod(create)
        yield
    finally:
        for name, value in saved.items():
            setattr(factory, name, value)
