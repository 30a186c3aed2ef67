"""Make a finished, checked scenario look like a recorded log (`RealismConfig`, docs/worlds.md).

Every change here is observation-side: the simulation, the expert and the checks ran on the true
world, and what is changed is what a recorded log would show of it (or lack). Each property is
drawn per scenario with its own random stream (`default_rng([*seed_material, property index])`), so
switching one property on or off never changes what another one does, and the same scenario seed
always gives the same result.
"""

from __future__ import annotations

import copy
import math
from typing import Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np
import shapely
from shapely.geometry import LineString, Polygon

from polaris_planner.scene.polylines import arc_length
from polaris_planner.scene.schema import Lane, LightStatus, Scenario, TrackType, Tracks
from polaris_planner.time_sampling import DT
from polaris_planner.worlds.config import RealismConfig, WorldConfig
from polaris_planner.worlds.export import observe_tracks
from polaris_planner.worlds.geometry import box_corners, boxes_overlap, polygon_ring, resample, tangents

MIN_LANE_WIDTH = 2.7  # m: width variation never makes a lane narrower
CROWD_OFFSET_RANGE = (1.0, 4.0)  # m from the road edge to a pedestrian's sidewalk line
CROWD_SPEED_RANGE = (1.0, 1.5)  # m/s
CROWD_STANDING_SHARE = 0.4
PEDESTRIAN_SIZE = (0.6, 0.6, 1.75)  # m: length, width, height
DRIVABLE_CLEARANCE = 0.3  # m: added objects and pedestrians stay this far off the drivable area
OBJECT_CLEARANCE = 0.3  # m between an added object and any other box
CLUTTER_GAP_RANGE = (0.2, 1.0)  # m between the road edge and a clutter box
# kind: (track type, length, width, height, share)
CLUTTER_KINDS: Tuple[Tuple[TrackType, float, float, float, float], ...] = (
    (TrackType.STATIC_OBJECT, 0.35, 0.35, 0.7, 0.4),  # traffic cone
    (TrackType.STATIC_OBJECT, 0.25, 0.25, 1.0, 0.3),  # bollard
    (TrackType.VEHICLE, 4.6, 1.9, 1.6, 0.3),  # car parked at the kerb
)


def observe(scenario: Scenario, config: WorldConfig, seed_material: Sequence[int]) -> Scenario:
    """A copy of `scenario` with the realism properties drawn for it (the input is left unchanged)."""
    realism = config.realism
    observed = copy.deepcopy(scenario)
    steps: List[Tuple[float, Callable[[Scenario, WorldConfig, np.random.Generator], None]]] = [
        (realism.unknown_speed_limit_share, _unknown_speed_limits),
        (realism.hidden_light_share, _hide_lights),
        (realism.width_variation_share, _vary_widths),
        (realism.clutter_share, _add_clutter),
        (realism.crowd_share, _add_crowd),
        (realism.split_share, _split_lanes),
        (realism.resample_share, _resample_lanes),
        (realism.short_track_share, _shorten_tracks),
    ]
    for index, (share, apply) in enumerate(steps):
        rng = np.random.default_rng([*map(int, seed_material), index])
        if share > 0.0 and rng.random() < share:
            apply(observed, config, rng)
    return observed


# ------------------------------------------------------------------------------------ attributes


def _unknown_speed_limits(scenario: Scenario, config: WorldConfig, rng: np.random.Generator) -> None:
    for lane in scenario.map.lanes:
        lane.speed_limit = None


def visible_light_steps(scenario: Scenario, realism: RealismConfig, stopped_speed: float) -> np.ndarray:
    """(T,) steps whose light states stay visible when lights are hidden: those within
    `light_reveal_steps` before (or at) a step where the ego stands first in line at a red or yellow
    light, i.e. where nothing but the light explains the expert's stop (docs/worlds.md)."""
    lights = scenario.traffic_lights
    visible = np.zeros(scenario.num_steps, dtype=bool)
    column = {lane_id: k for k, lane_id in enumerate(lights.lane_ids)}
    pose = scenario.ego.pose
    front = pose[:, :2] + scenario.ego.vehicle.front_length * np.stack([np.cos(pose[:, 2]), np.sin(pose[:, 2])], axis=1)
    stopped = np.abs(scenario.ego.velocity[:, 0]) < stopped_speed
    for line in scenario.map.stop_lines:
        governed = [column[i] for i in line.lane_ids if i in column]
        if not governed:
            continue
        near = shapely.distance(Polygon(line.polygon), shapely.points(front)) <= realism.light_stop_reach
        status = lights.status[:, governed]
        held = ((status == int(LightStatus.RED)) | (status == int(LightStatus.YELLOW))).any(axis=1)
        for t in np.nonzero(stopped & near & held)[0]:
            visible[max(0, t - realism.light_reveal_steps) : t + 1] = True
    return visible


def _hide_lights(scenario: Scenario, config: WorldConfig, rng: np.random.Generator) -> None:
    lights = scenario.traffic_lights
    if not lights.lane_ids:
        return
    visible = visible_light_steps(scenario, config.realism, config.behaviour.stopped_speed)
    lights.status = np.where(visible[:, None], lights.status, int(LightStatus.UNKNOWN)).astype(np.int64)


# ---------------------------------------------------------------------------------- lane geometry


def _narrowing(length: float, limit: float, realism: RealismConfig, rng: np.random.Generator) -> Callable[[np.ndarray], np.ndarray]:
    """A smooth inward shift (0 .. limit m) as a function of arc length: raised cosines of random phase."""
    wavelength = rng.uniform(*realism.width_wavelength_range)
    phase = rng.uniform(0.0, 2.0 * math.pi)
    depth = rng.uniform(0.3, 1.0) * limit
    return lambda s: depth * 0.5 * (1.0 - np.cos(2.0 * math.pi * s / wavelength + phase))


def _shift(xy: np.ndarray, offset: np.ndarray) -> np.ndarray:
    t = tangents(xy)
    return xy + offset[:, None] * np.stack([-t[:, 1], t[:, 0]], axis=1)


def _lane_width(lane: Lane) -> float:
    """The narrower of the lane's widths at its two ends."""
    return float(min(np.linalg.norm(lane.left_boundary[0] - lane.right_boundary[0]),
                     np.linalg.norm(lane.left_boundary[-1] - lane.right_boundary[-1])))


def _vary_widths(scenario: Scenario, config: WorldConfig, rng: np.random.Generator) -> None:
    """Painted lanes narrow and widen along the road: each roadblock's outer boundaries move inward
    (the road surface, the drivable area, stays as it is; centerlines, which the network reads, too)."""
    lanes = scenario.map.lane_by_id()
    for block in scenario.map.roadblocks:
        if block.is_connector:
            continue
        first, last = lanes[block.lane_ids[0]], lanes[block.lane_ids[-1]]
        sides = 2 if first is last else 1  # how many of the lane's own boundaries move in
        for lane, sign, attribute in ((first, -1.0, "left_boundary"), (last, 1.0, "right_boundary")):
            limit = min(config.realism.max_narrowing, max(0.0, (_lane_width(lane) - MIN_LANE_WIDTH) / sides))
            boundary = getattr(lane, attribute)
            shift = _narrowing(float(arc_length(boundary)[-1]), limit, config.realism, rng)(arc_length(boundary))
            setattr(lane, attribute, _shift(boundary, sign * shift))
        block.polygon = polygon_ring(first.left_boundary, last.right_boundary)


def _resample_lanes(scenario: Scenario, config: WorldConfig, rng: np.random.Generator) -> None:
    """Each lane's polylines stored at its own spacing, as maps from other sources come."""
    for lane in scenario.map.lanes:
        spacing = rng.uniform(*config.realism.spacing_range)
        lane.centerline = resample(lane.centerline, spacing)
        lane.left_boundary = resample(lane.left_boundary, spacing)
        lane.right_boundary = resample(lane.right_boundary, spacing)


def _cut(xy: np.ndarray, fractions: np.ndarray) -> List[np.ndarray]:
    """The polyline cut at `fractions` (0 < f < 1, increasing) of its arc length, cut points shared."""
    s = arc_length(xy)
    cuts = fractions * s[-1]
    points = np.stack([np.interp(cuts, s, xy[:, 0]), np.interp(cuts, s, xy[:, 1])], axis=1)
    bounds = np.concatenate([[0.0], cuts, [s[-1]]])
    pieces = []
    for k in range(len(bounds) - 1):
        inside = (s > bounds[k]) & (s < bounds[k + 1])
        start = xy[:1] if k == 0 else points[k - 1 : k]
        end = xy[-1:] if k == len(bounds) - 2 else points[k : k + 1]
        pieces.append(np.concatenate([start, xy[inside], end]))
    return pieces


def _piece_fractions(length: float, realism: RealismConfig, rng: np.random.Generator) -> np.ndarray:
    low, high = realism.split_length_range
    cuts, position = [], rng.uniform(low, high)
    while position < length - low:
        cuts.append(position)
        position += rng.uniform(low, high)
    return np.array(cuts) / length


def _split_lanes(scenario: Scenario, config: WorldConfig, rng: np.random.Generator) -> None:
    """Lanes cut into serial pieces (lanes of 5 m to a few hundred metres, as real maps have): each
    roadblock of lanes becomes a chain of roadblocks, every lane cut at the same fractions; the first
    piece keeps the old id, so links into a lane stay valid and links out of it move to its last piece."""
    m = scenario.map
    lanes = m.lane_by_id()
    next_id = 1 + max(int(i) for i in [*lanes, *(b.id for b in m.roadblocks),
                                        *(a.id for layer in (m.drivable_areas, m.crosswalks, m.stop_lines, m.carparks,
                                                              m.pickup_dropoffs, m.intersections) for a in layer)])
    lane_pieces: Dict[str, List[str]] = {}
    block_pieces: Dict[str, List[str]] = {}
    new_lanes: Dict[str, Lane] = {}
    new_blocks = []
    piece_index: Dict[str, int] = {}  # lane piece id -> its index along the old lane
    for block in m.roadblocks:
        members = [lanes[i] for i in block.lane_ids]
        length = min(float(arc_length(lane.centerline)[-1]) for lane in members)
        fractions = np.array([]) if block.is_connector else _piece_fractions(length, config.realism, rng)
        count = len(fractions) + 1
        block_ids = [block.id] + [str(next_id + k) for k in range(count - 1)]
        next_id += count - 1
        block_pieces[block.id] = block_ids
        for lane in members:
            ids = [lane.id] + [str(next_id + k) for k in range(count - 1)]
            next_id += count - 1
            lane_pieces[lane.id] = ids
            geometry = [_cut(getattr(lane, name), fractions) for name in ("centerline", "left_boundary", "right_boundary")]
            for k, piece_id in enumerate(ids):
                piece_index[piece_id] = k
                piece = copy.copy(lane)
                piece.id, piece.roadblock_id = piece_id, block_ids[k]
                piece.centerline, piece.left_boundary, piece.right_boundary = (g[k] for g in geometry)
                piece.predecessors = list(lane.predecessors) if k == 0 else [ids[k - 1]]
                piece.successors = list(lane.successors) if k == count - 1 else [ids[k + 1]]
                new_lanes[piece_id] = piece
        for k, piece_id in enumerate(block_ids):
            piece = copy.copy(block)
            piece.id = piece_id
            piece.lane_ids = [lane_pieces[lane.id][k] for lane in members]
            first, last = new_lanes[piece.lane_ids[0]], new_lanes[piece.lane_ids[-1]]
            piece.polygon = block.polygon if count == 1 else polygon_ring(first.left_boundary, last.right_boundary)
            piece.predecessors = list(block.predecessors) if k == 0 else [block_ids[k - 1]]
            piece.successors = list(block.successors) if k == count - 1 else [block_ids[k + 1]]
            new_blocks.append(piece)
    for lane in new_lanes.values():
        if piece_index[lane.id] == 0:  # inherited: a link to an old lane's end is a link to its last piece
            lane.predecessors = [lane_pieces[i][-1] for i in lane.predecessors]
        lane.left_neighbor = _piece_at(lane.left_neighbor, piece_index[lane.id], lane_pieces)
        lane.right_neighbor = _piece_at(lane.right_neighbor, piece_index[lane.id], lane_pieces)
    for block in new_blocks:
        if block.id in block_pieces:  # a first piece (it kept the old id)
            block.predecessors = [block_pieces[i][-1] for i in block.predecessors]
    for area in m.stop_lines + m.crosswalks:
        area.lane_ids = _pieces_in(area.polygon, area.lane_ids, lane_pieces, new_lanes)
    m.lanes, m.roadblocks = list(new_lanes.values()), new_blocks
    scenario.route_roadblock_ids = [piece for block_id in scenario.route_roadblock_ids for piece in block_pieces.get(block_id, [block_id])]


def _piece_at(neighbor: Optional[str], index: int, lane_pieces: Dict[str, List[str]]) -> Optional[str]:
    """The old neighbour's piece beside piece `index` (the same roadblock, so the same cuts)."""
    if neighbor is None:
        return None
    ids = lane_pieces[neighbor]
    return ids[min(index, len(ids) - 1)]


def _pieces_in(polygon: np.ndarray, lane_ids: Sequence[str], lane_pieces: Dict[str, List[str]], lanes: Dict[str, Lane]) -> List[str]:
    area = Polygon(polygon)
    result = []
    for lane_id in lane_ids:
        pieces = lane_pieces.get(lane_id, [lane_id])
        hits = [p for p in pieces if LineString(lanes[p].centerline).intersects(area)]
        result += hits or pieces[-1:]
    return result


# ---------------------------------------------------------------------------------- added agents


def _road_edges(scenario: Scenario, radius: float) -> List[Tuple[np.ndarray, float]]:
    """Outer boundaries of the roadblocks of lanes near the ego's start, each with its outward side
    (+1: to the polyline's left); which of them are kerbs the drivable-area test decides."""
    lanes = scenario.map.lane_by_id()
    centre = scenario.ego.pose[scenario.start_index, :2]
    edges = []
    for block in scenario.map.roadblocks:
        if block.is_connector:
            continue
        for boundary, side in ((lanes[block.lane_ids[0]].left_boundary, 1.0), (lanes[block.lane_ids[-1]].right_boundary, -1.0)):
            near = boundary[np.linalg.norm(boundary - centre, axis=1) <= radius]
            if len(near) >= 2:
                edges.append((near, side))
    return edges


def _point_on_edges(edges, rng) -> Tuple[np.ndarray, np.ndarray, int, float]:
    """A uniformly drawn point on the edges: (xy, outward unit normal, edge index, arc length along it)."""
    lengths = np.array([arc_length(e)[-1] for e, _ in edges])
    k = int(rng.choice(len(edges), p=lengths / lengths.sum()))
    xy, side = edges[k]
    s = arc_length(xy)
    at = rng.uniform(0.0, s[-1])
    point = np.array([np.interp(at, s, xy[:, 0]), np.interp(at, s, xy[:, 1])])
    t = tangents(xy)
    j = min(int(np.searchsorted(s, at)), len(xy) - 1)
    normal = side * np.array([-t[j, 1], t[j, 0]])
    return point, normal, k, float(at)


def _grown_drivable_area(scenario: Scenario):
    """The drivable area grown by the clearance that added objects and pedestrians keep from it."""
    area = shapely.union_all([Polygon(a.polygon) for a in scenario.map.drivable_areas]).buffer(DRIVABLE_CLEARANCE)
    shapely.prepare(area)
    return area


def _clear_of_tracks(pose: np.ndarray, length: float, width: float, scenario: Scenario) -> bool:
    """A new box at (T, 3) poses keeps `OBJECT_CLEARANCE` from every valid track box at every step
    (bounding circles first, then the separating-axis test on the pairs they cannot rule out)."""
    tracks = scenario.tracks
    if tracks.count == 0:
        return True
    reach = 0.5 * (np.hypot(tracks.size[:, 0], tracks.size[:, 1]) + math.hypot(length, width)) + OBJECT_CLEARANCE
    distance = np.linalg.norm(tracks.pose[..., :2] - pose[None, :, :2], axis=-1)
    k, t = np.nonzero((distance < reach[:, None]) & tracks.valid)
    if len(k) == 0:
        return True
    theirs = box_corners(tracks.pose[k, t, :2], tracks.pose[k, t, 2], tracks.size[k, 0], tracks.size[k, 1])
    mine = box_corners(pose[t, :2], pose[t, 2], np.full(len(t), length), np.full(len(t), width))
    return not boxes_overlap(mine, theirs, margin=OBJECT_CLEARANCE).any()


def _count(edges, per_100m: float, rng) -> int:
    total = sum(float(arc_length(e)[-1]) for e, _ in edges)
    return int(rng.poisson(per_100m * total / 100.0)) if edges else 0


def _append_track(scenario: Scenario, config: WorldConfig, prefix: str, kind: TrackType, size: Sequence[float],
                  pose: np.ndarray, velocity: np.ndarray, rng) -> None:
    """Add one track (`prefix-NNN`), observed like the simulated ones (`PerceptionConfig`)."""
    tracks = scenario.tracks
    number = sum(1 for i in tracks.track_ids if i.startswith(f"{prefix}-"))
    new_pose, new_velocity, new_valid = observe_tracks(
        pose[None], velocity[None], np.ones((1, scenario.num_steps), dtype=bool), scenario.ego.pose[:, :2],
        config.perception, rng)
    scenario.tracks = Tracks(
        track_ids=list(tracks.track_ids) + [f"{prefix}-{number:03d}"],
        types=np.concatenate([tracks.types, [int(kind)]]).astype(np.int64),
        size=np.concatenate([tracks.size, np.asarray([size], dtype=np.float64)]),
        pose=np.concatenate([tracks.pose, new_pose]),
        velocity=np.concatenate([tracks.velocity, new_velocity]),
        valid=np.concatenate([tracks.valid, new_valid]),
    )


def _add_clutter(scenario: Scenario, config: WorldConfig, rng: np.random.Generator) -> None:
    """Cones, bollards and parked cars standing just off the kerb, where nothing drives."""
    edges = _road_edges(scenario, config.realism.realism_radius)
    area = _grown_drivable_area(scenario)
    shares = np.array([kind[4] for kind in CLUTTER_KINDS])
    steps = scenario.num_steps
    for _ in range(_count(edges, config.realism.clutter_per_100m, rng)):
        track_type, length, width, height, _ = CLUTTER_KINDS[int(rng.choice(len(CLUTTER_KINDS), p=shares / shares.sum()))]
        point, normal, _, _ = _point_on_edges(edges, rng)
        centre = point + normal * (rng.uniform(*CLUTTER_GAP_RANGE) + 0.5 * width)
        heading = math.atan2(-normal[0], normal[1])  # along the edge (either way: the boxes are symmetric)
        corners = box_corners(centre[None], np.array([heading]), np.array([length]), np.array([width]))[0]
        pose = np.tile([centre[0], centre[1], heading], (steps, 1))
        if area.intersects(Polygon(corners)) or not _clear_of_tracks(pose, length, width, scenario):
            continue
        _append_track(scenario, config, "clutter", track_type, (length, width, height), pose, np.zeros((steps, 2)), rng)


def _add_crowd(scenario: Scenario, config: WorldConfig, rng: np.random.Generator) -> None:
    """Pedestrians standing or walking along the sidewalks; a walker stops where its line would
    enter the drivable area (a kerb corner), so nobody new steps onto the road."""
    edges = _road_edges(scenario, config.realism.realism_radius)
    area = _grown_drivable_area(scenario)
    steps = scenario.num_steps
    for _ in range(_count(edges, config.realism.crowd_per_100m, rng)):
        _, _, k, at = _point_on_edges(edges, rng)
        edge, side = edges[k]
        line = resample(edge, 0.5)
        line = _shift(line, np.full(len(line), side * rng.uniform(*CROWD_OFFSET_RANGE)))
        s = arc_length(line)
        speed = 0.0 if rng.random() < CROWD_STANDING_SHARE else rng.uniform(*CROWD_SPEED_RANGE) * rng.choice([-1.0, 1.0])
        position = np.clip(at + speed * DT * (np.arange(steps) - scenario.start_index), 0.0, s[-1])
        xy = np.stack([np.interp(position, s, line[:, 0]), np.interp(position, s, line[:, 1])], axis=1)
        on_road = shapely.contains_xy(area, xy[:, 0], xy[:, 1])
        if on_road[scenario.start_index]:
            continue
        # stand still at the last point before the line meets the road, on either side of the start
        for t in range(scenario.start_index + 1, steps):
            if on_road[t]:
                xy[t] = xy[t - 1]
                on_road[t] = False
        for t in range(scenario.start_index - 1, -1, -1):
            if on_road[t]:
                xy[t] = xy[t + 1]
                on_road[t] = False
        velocity = np.gradient(xy, DT, axis=0)
        moving = np.linalg.norm(velocity, axis=1) > 0.05
        tangent = tangents(line)[min(int(np.searchsorted(s, at)), len(line) - 1)]
        heading = np.where(moving, np.arctan2(velocity[:, 1], velocity[:, 0]), math.atan2(tangent[1], tangent[0]))
        pose = np.column_stack([xy, heading])
        if not _clear_of_tracks(pose, PEDESTRIAN_SIZE[0], PEDESTRIAN_SIZE[1], scenario):
            continue
        _append_track(scenario, config, "crowd", TrackType.PEDESTRIAN, PEDESTRIAN_SIZE, pose, velocity, rng)


def _shorten_tracks(scenario: Scenario, config: WorldConfig, rng: np.random.Generator) -> None:
    """A share of the tracks observed only over a random stretch of the log, as a tracker's tracks
    start late and end early (occlusion, range); the simulation's own tracks and the added ones alike."""
    realism = config.realism
    valid = scenario.tracks.valid
    steps = valid.shape[1]
    for k in np.nonzero(rng.random(valid.shape[0]) < realism.short_track_fraction)[0]:
        begin = int(rng.integers(steps))
        end = begin + int(round(rng.uniform(*realism.short_track_duration) / DT))
        valid[k, :begin] = False
        valid[k, end:] = False
