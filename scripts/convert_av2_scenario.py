"""Worked example: convert one Argoverse 2 motion-forecasting scenario into a .polaris.npz file.

It shows how little a converter needs with ScenarioBuilder: no roadblocks, speed limits, box sizes,
accelerations or route exist in AV2, and the builder derives or defaults each of them. AV2 logs are
11 s long (5 s observed + 6 s future): from the current step the nuPlan bridge simulates 5.5 s closed
loop (open-loop scores need 8 s of future). They are written with require_simulation_length=False,
since a route derived from a short ego path can be empty.

    python scripts/convert_av2_scenario.py /path/to/<scenario_id> OUT_DIR [--recompute-centerlines]

Assumptions: the AV track ("AV") is the ego and its position is the rear axle (AV2's ego-vehicle
frame origin); other positions are box centres; AV2 velocities are global. The table is read with the
package's pyarrow reader (`polaris_planner.av2.reader`); the map's own JSON gives the lanes' centerlines.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path
from typing import Dict, List, Optional, Sequence

import numpy as np

from polaris_planner.av2.reader import Av2Tracks, read_scenario_table, scenario_files
from polaris_planner.scene import ScenarioBuilder, save_scenario
from polaris_planner.scene.kinematics import global_to_body
from polaris_planner.scene.schema import Scenario, TrackType

logger = logging.getLogger("convert_av2_scenario")

AV2_STEP_US = 100_000
AV2_CURRENT_STEP = 49  # the last of the 50 observed steps
EGO_TRACK_ID = "AV"
DRIVABLE_LANE_TYPES = ("VEHICLE", "BUS")  # bike lanes are not part of a car's road network
AV2_TYPES: Dict[str, TrackType] = {
    "vehicle": TrackType.VEHICLE,
    "bus": TrackType.VEHICLE,
    "pedestrian": TrackType.PEDESTRIAN,
    "cyclist": TrackType.BICYCLE,
    "motorcyclist": TrackType.BICYCLE,
    "riderless_bicycle": TrackType.BICYCLE,
}  # everything else (static, background, construction, unknown) -> STATIC_OBJECT


def _xy(points: Sequence[Dict[str, float]]) -> np.ndarray:
    return np.array([[point["x"], point["y"]] for point in points], dtype=np.float64)


def _add_map(builder: ScenarioBuilder, archive: Dict, recompute_centerlines: bool) -> None:
    segments = {str(key): value for key, value in archive["lane_segments"].items() if value["lane_type"] in DRIVABLE_LANE_TYPES}

    # The archive is cropped around the scenario: links to lanes outside it (or to bike lanes) are dropped.
    def known(lane_ids: Sequence[int]) -> List[str]:
        return [str(lane_id) for lane_id in lane_ids if str(lane_id) in segments]

    def neighbour(lane_id: Optional[int]) -> Optional[str]:
        return str(lane_id) if lane_id is not None and str(lane_id) in segments else None

    for lane_id, segment in segments.items():
        builder.add_lane(
            lane_id,
            centerline=None if recompute_centerlines else _xy(segment["centerline"]),
            left_boundary=_xy(segment["left_lane_boundary"]),
            right_boundary=_xy(segment["right_lane_boundary"]),
            predecessors=known(segment["predecessors"]),
            successors=known(segment["successors"]),
            left_neighbor=neighbour(segment["left_neighbor_id"]),
            right_neighbor=neighbour(segment["right_neighbor_id"]),
            is_connector=bool(segment["is_intersection"]),
        )
    for area_id, area in archive["drivable_areas"].items():
        builder.add_drivable_area(f"drivable_{area_id}", _xy(area["area_boundary"]))
    for crossing_id, crossing in archive["pedestrian_crossings"].items():
        outline = np.concatenate([_xy(crossing["edge1"]), _xy(crossing["edge2"])[::-1]])
        builder.add_crosswalk(f"crosswalk_{crossing_id}", outline)


def _add_agents(builder: ScenarioBuilder, tracks: Av2Tracks) -> None:
    for row, track_id in enumerate(tracks.track_ids):
        valid = tracks.valid[row]
        pose = np.full((len(valid), 3), np.nan)
        velocity = np.full((len(valid), 2), np.nan)
        pose[valid] = np.column_stack([tracks.position[row, valid], tracks.heading[row, valid]])
        velocity[valid] = tracks.velocity[row, valid]
        if track_id == EGO_TRACK_ID:
            if not valid.all():
                raise ValueError(f"the AV track covers {int(valid.sum())} of {len(valid)} steps; the ego must be present throughout")
            builder.set_ego(pose, velocity=global_to_body(velocity, pose[:, 2]))
        else:
            kind = AV2_TYPES.get(tracks.object_types[row], TrackType.STATIC_OBJECT)
            builder.add_track(track_id, kind, None, pose, velocity=velocity)


def convert_av2_scenario(scenario_dir: Path, recompute_centerlines: bool = False) -> Scenario:
    """One AV2 scenario folder (scenario_<id>.parquet + log_map_archive_<id>.json) -> a short-log Scenario."""
    table_path, map_path = scenario_files(scenario_dir)
    recorded = read_scenario_table(table_path)
    archive = json.loads(map_path.read_text())
    first_us = int(round(recorded.start_timestamp_ns / 1000.0))  # ns -> us
    builder = ScenarioBuilder(recorded.scenario_id, "unknown", recorded.scenario_id, f"av2-{recorded.city}", source="argoverse2")
    builder.set_timestamps(first_us + AV2_STEP_US * np.arange(recorded.num_steps), AV2_CURRENT_STEP)
    _add_agents(builder, recorded.tracks)
    _add_map(builder, archive, recompute_centerlines)
    return builder.build(require_simulation_length=False)


def main(argv: Optional[List[str]] = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scenario_dir", type=Path, help="an AV2 scenario folder")
    parser.add_argument("out_dir", type=Path, help="where <scenario_id>.polaris.npz is written")
    parser.add_argument("--recompute-centerlines", action="store_true", help="derive centerlines from the boundaries")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    scenario = convert_av2_scenario(args.scenario_dir, args.recompute_centerlines)
    args.out_dir.mkdir(parents=True, exist_ok=True)
    path = save_scenario(scenario, args.out_dir / f"{scenario.metadata.token}.polaris.npz", require_simulation_length=False)
    logger.info("wrote %s: %d steps, %d tracks, %d lanes, %d roadblocks, route %s", path, scenario.num_steps,
                scenario.tracks.count, len(scenario.map.lanes), len(scenario.map.roadblocks), scenario.route_roadblock_ids)
    return 0


if __name__ == "__main__":
    sys.exit(main())
