"""Map factory: builds a scenario's map from its name, as nuBoard asks (`scenario.map_api.map_name`).

Every scenario file carries its own map geometry, and scenarios of one city may share a map name
(`map_names` then selects by city), so the map a scenario serves is named by its key,
`<map_name>@<token>`: one geometry per key. Keys resolve through a table of map sources: the scenario
builder registers the maps of the scenarios it builds, and a scenario registers its map when it is
loaded in a process (nuBoard unpickles a simulation log's scenario before it asks for the map), so keys
resolve in every process that has seen the scenario. A plain map name resolves when one scenario uses
it and is refused with a clear error when several do.
"""

from __future__ import annotations

import threading
from typing import Dict, List, Mapping, Optional

from nuplan.common.maps.abstract_map import AbstractMap
from nuplan.common.maps.abstract_map_factory import AbstractMapFactory

from polaris_planner.nuplan.map.map_api import MapSource, map_from_source

_REGISTRY: Dict[str, MapSource] = {}
_REGISTRY_LOCK = threading.Lock()
KEY_SEPARATOR = "@"


def map_key(map_name: str, token: str) -> str:
    """The name a scenario's map is served under: its map name and the scenario's token."""
    return f"{map_name}{KEY_SEPARATOR}{token}"


def register_map_source(key: str, source: MapSource) -> None:
    """Remember where the map with this key comes from."""
    with _REGISTRY_LOCK:
        _REGISTRY[key] = source


def registered_map_sources() -> Dict[str, MapSource]:
    with _REGISTRY_LOCK:
        return dict(_REGISTRY)


class PolarisMapFactory(AbstractMapFactory):
    """Resolves map keys (or plain names used by one scenario) through its own table first, then the
    process-wide registry."""

    def __init__(self, sources: Optional[Mapping[str, MapSource]] = None):
        self._sources: Dict[str, MapSource] = dict(sources or {})

    def build_map_from_name(self, map_name: str) -> AbstractMap:
        known = {**registered_map_sources(), **self._sources}
        if map_name in known:
            return map_from_source(known[map_name])
        sharing: List[str] = sorted(key for key in known if key.rpartition(KEY_SEPARATOR)[0] == map_name)
        if len(sharing) == 1:
            return map_from_source(known[sharing[0]])
        if sharing:
            shown = ", ".join(repr(key) for key in sharing[:3]) + (", ..." if len(sharing) > 3 else "")
            raise ValueError(
                f"map name {map_name!r} is shared by {len(sharing)} scenarios, each with its own geometry: "
                f"ask for one by its key ({shown}; a scenario's `map_api.map_name`)"
            )
        raise ValueError(
            f"unknown synthetic map {map_name!r}: no scenario using it was built or loaded in this process; "
            "pass the folder of its scenario files as scenario_builder.path=DIR"
        )
