"""The devkit's ScenarioFilter applied to synthetic scenarios, in the devkit's own order.

Selection by type, token, log name and map name reads only headers (no log is loaded). The remaining
filters run in NuPlanScenarioBuilder's sequence (per-type count, total limit, timestamp spacing, ego
displacement, ego start/stop, route presence) and reuse the devkit's own functions wherever they only
need the AbstractScenario interface. Two settings differ by necessity:
- `timestamp_threshold_s` spaces scenarios of one type within each log: synthetic logs all start at the
  same clock time, so the devkit's comparison across logs would keep one scenario per type;
- `token_set_path` selects by nuPlan lidar_pc tokens, which synthetic logs do not have: it is refused.
`remove_invalid_goals` keeps everything: every loaded scenario has a validated, finite mission goal.
"""

from __future__ import annotations

import logging
from collections import defaultdict
from typing import Callable, Dict, Iterable, List, Optional, Sequence, Set, TypeVar

from nuplan.planning.scenario_builder.nuplan_db.nuplan_scenario_filter_utils import (
    filter_ego_has_route,
    filter_ego_starts,
    filter_ego_stops,
    filter_non_stationary_ego,
    filter_num_scenarios_per_type,
    filter_total_num_scenarios,
)
from nuplan.planning.scenario_builder.scenario_filter import ScenarioFilter

from polaris_planner.nuplan.scenario_builder.scenario import PolarisScenario, ScenarioHeader
from polaris_planner.time_sampling import US_PER_S

logger = logging.getLogger(__name__)

ScenarioDict = Dict[str, List[PolarisScenario]]
T = TypeVar("T")


def wanted_tokens(scenario_filter: ScenarioFilter) -> Optional[Set[str]]:
    """Tokens the filter asks for; entries may be tokens or the devkit's (log_name, token) pairs."""
    if scenario_filter.scenario_tokens is None:
        return None
    tokens: Set[str] = set()
    for entry in scenario_filter.scenario_tokens:
        if isinstance(entry, str):
            tokens.add(entry)
        elif isinstance(entry, Sequence) and len(entry) == 2:
            tokens.add(str(entry[1]))
        else:
            raise ValueError(f"scenario_tokens entry {entry!r} is neither a token nor a (log_name, token) pair")
    return tokens


def check_supported(scenario_filter: ScenarioFilter) -> None:
    """Refuse settings that cannot mean anything for synthetic logs."""
    if scenario_filter.token_set_path is not None and scenario_filter.fraction_in_token_set_threshold is not None:
        raise ValueError(
            "scenario_filter.token_set_path selects scenarios by nuPlan lidar_pc tokens; synthetic scenarios have "
            "none. Use scenario_filter.scenario_tokens to pick scenarios by token."
        )


def select_by_header(items: Iterable[T], header_of: Callable[[T], ScenarioHeader], scenario_filter: ScenarioFilter) -> List[T]:
    """Items whose header passes the type, token, log-name and map-name selections."""
    types = set(scenario_filter.scenario_types) if scenario_filter.scenario_types is not None else None
    tokens = wanted_tokens(scenario_filter)
    logs = set(scenario_filter.log_names) if scenario_filter.log_names is not None else None
    maps = set(scenario_filter.map_names) if scenario_filter.map_names is not None else None
    kept = []
    for item in items:
        header = header_of(item)
        if types is not None and header.scenario_type not in types:
            continue
        if tokens is not None and header.token not in tokens:
            continue
        if logs is not None and header.log_name not in logs:
            continue
        if maps is not None and header.map_name not in maps:
            continue
        kept.append(item)
    return kept


def explain_empty(headers: Sequence[ScenarioHeader], scenario_filter: ScenarioFilter) -> str:
    """Which selection removed every candidate, for the warning of an empty result."""
    if not headers:
        return "there were no candidate scenarios"
    checks = (
        ("scenario_types", scenario_filter.scenario_types, lambda h: h.scenario_type),
        ("scenario_tokens", wanted_tokens(scenario_filter), lambda h: h.token),
        ("log_names", scenario_filter.log_names, lambda h: h.log_name),
        ("map_names", scenario_filter.map_names, lambda h: h.map_name),
    )
    reasons = []
    for name, allowed, field in checks:
        if allowed is not None and not any(field(h) in set(allowed) for h in headers):
            reasons.append(f"{name} ({len(allowed)} values) matches none of the {len(headers)} candidates")
    return "; ".join(reasons) or "the combination of type, token, log and map selections matches none"


def space_by_timestamp(scenario_dict: ScenarioDict, threshold_s: float) -> ScenarioDict:
    """Within each (type, log), keep scenarios starting at least `threshold_s` after the last kept one."""
    result: ScenarioDict = {}
    for scenario_type, scenarios in scenario_dict.items():
        by_log: Dict[str, List[PolarisScenario]] = defaultdict(list)
        for scenario in scenarios:
            by_log[scenario.log_name].append(scenario)
        kept_ids = set()
        for members in by_log.values():
            next_allowed_us: Optional[float] = None
            for scenario in sorted(members, key=lambda s: s.header.start_timestamp_us):
                start_us = scenario.header.start_timestamp_us
                if next_allowed_us is None or start_us >= next_allowed_us:
                    kept_ids.add(id(scenario))
                    next_allowed_us = start_us + threshold_s * US_PER_S
        result[scenario_type] = [scenario for scenario in scenarios if id(scenario) in kept_ids]
    return result


def apply_filters(scenario_dict: ScenarioDict, scenario_filter: ScenarioFilter) -> ScenarioDict:
    """Everything after the header selection, in NuPlanScenarioBuilder's order."""
    f = scenario_filter
    if f.num_scenarios_per_type is not None:
        scenario_dict = filter_num_scenarios_per_type(scenario_dict, f.num_scenarios_per_type, randomize=f.shuffle)
    if f.limit_total_scenarios is not None:
        scenario_dict = filter_total_num_scenarios(scenario_dict, f.limit_total_scenarios, randomize=f.shuffle)
    if f.timestamp_threshold_s is not None:
        scenario_dict = space_by_timestamp(scenario_dict, f.timestamp_threshold_s)
    if f.ego_displacement_minimum_m is not None:
        scenario_dict = filter_non_stationary_ego(scenario_dict, f.ego_displacement_minimum_m)
    if f.ego_start_speed_threshold is not None:
        scenario_dict = filter_ego_starts(scenario_dict, f.ego_start_speed_threshold, f.speed_noise_tolerance)
    if f.ego_stop_speed_threshold is not None:
        scenario_dict = filter_ego_stops(scenario_dict, f.ego_stop_speed_threshold, f.speed_noise_tolerance)
    if f.ego_route_radius is not None:
        scenario_dict = filter_ego_has_route(scenario_dict, f.ego_route_radius)
    return {key: value for key, value in scenario_dict.items() if value}
