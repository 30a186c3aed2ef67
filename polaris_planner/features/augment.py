"""Copycat counter-measures, applied to finished samples (so cached features can be re-augmented).

Ego state perturbation: pretend the ego currently stands at a small random offset (dx, dy, dyaw) from
where the expert was, with its current velocity scaled. The ego's own past moves rigidly with it (its
motion stays self-consistent); everything that belongs to the world (map, other agents, and ALL
targets, including the ego's expert future) keeps its global position and is re-expressed in the new
ego frame. The network thus learns to return to the expert path instead of extrapolating its past.
Selection and radius were decided before the shift, so order and bounds may be off by the offset.
With `perturb_history="drift"` the ego's past instead starts on the expert's path and bends into the
offset, growing linearly to the full offset now: the past a closed loop produces when the planner has
drifted, which a network must learn not to extrapolate.

History dropout: hide the ego's past, keeping only its current state.
"""

from __future__ import annotations

import numpy as np

from polaris_planner.contract import PolarisSample
from polaris_planner.features.config import PERTURB_HISTORY_MODES, AugmentationConfig
from polaris_planner.geometry.polar import polar_to_vector, pose_to_local, rotate_vectors, vector_to_polar, wrap_angle


def _move(xy: np.ndarray, heading: np.ndarray | None, valid: np.ndarray, origin: np.ndarray):
    """World positions/headings into the frame of `origin`, padding kept at 0."""
    pose = np.concatenate([xy.astype(np.float64), (np.zeros(xy.shape[:-1]) if heading is None else heading)[..., None]],
                          axis=-1)
    local = np.where(valid[..., None], pose_to_local(pose, origin), 0.0)
    return local[..., :2], local[..., 2]


def perturb_ego(sample: PolarisSample, dx: float, dy: float, dyaw: float, speed_scale: float,
                history: str = "rigid") -> PolarisSample:
    """The sample as seen from an ego whose current pose is (dx, dy, dyaw) in the original ego frame;
    `history` "rigid" or "drift" (module docstring)."""
    out = sample.copy()
    origin = np.array([dx, dy, dyaw], dtype=np.float64)
    world = np.arange(sample.agent_valid.shape[0]) > 0  # every agent but the ego is part of the world
    xy, heading = _move(sample.agent_history_xy, sample.agent_history_heading, sample.agent_history_valid, origin)
    velocity = np.where(sample.agent_history_valid[..., None],
                        rotate_vectors(sample.agent_history_velocity, -dyaw), 0.0)
    out.agent_history_xy[world] = xy[world]
    out.agent_history_heading[world] = heading[world]
    out.agent_history_velocity[world] = velocity[world]
    if history == "drift":
        _bend_ego_past(out, sample, xy[0], heading[0], dyaw)
    elif history not in PERTURB_HISTORY_MODES:
        raise ValueError(f"perturb_ego: history must be one of {PERTURB_HISTORY_MODES}, got {history!r}")
    out.agent_history_velocity[0, -1] = sample.agent_history_velocity[0, -1] * speed_scale
    xy, heading = _move(sample.agent_keypoint_xy, sample.agent_keypoint_heading, sample.agent_valid & world, origin)
    out.agent_keypoint_xy[world] = xy[world]
    out.agent_keypoint_heading[world] = heading[world]
    out.target_xy[:], out.target_heading[:] = _move(sample.target_xy, sample.target_heading, sample.target_valid,
                                                    origin)
    out.map_points_xy[:] = _move(sample.map_points_xy, None, sample.map_points_valid, origin)[0]
    out.map_keypoint_xy[:], out.map_keypoint_heading[:] = _move(
        sample.map_keypoint_xy, sample.map_keypoint_heading, sample.map_valid, origin)
    return out


def _bend_ego_past(out: PolarisSample, sample: PolarisSample, expert_xy: np.ndarray, expert_heading: np.ndarray,
                   dyaw: float) -> None:
    """The ego's past blended from the expert's (re-expressed in the new frame) at its oldest observed
    step to the rigidly moved one (its original ego-frame values) now, linearly in time."""
    valid = sample.agent_history_valid[0]
    steps = np.flatnonzero(valid)
    if steps.size < 2:
        return
    weight = np.zeros(valid.shape)
    weight[steps] = (steps - steps[0]) / (steps[-1] - steps[0])
    rigid_xy = sample.agent_history_xy[0]
    out.agent_history_xy[0] = np.where(valid[:, None], expert_xy + weight[:, None] * (rigid_xy - expert_xy), 0.0)
    # The expert's past is the rigid one turned by -dyaw: headings and velocities turn back with the weight.
    out.agent_history_heading[0] = np.where(valid, wrap_angle(expert_heading + weight * dyaw), 0.0)
    speed_direction = vector_to_polar(sample.agent_history_velocity[0].astype(np.float64))
    speed_direction[:, 1] -= (1.0 - weight) * dyaw
    out.agent_history_velocity[0] = np.where(valid[:, None], polar_to_vector(speed_direction), 0.0)


def drop_ego_history(sample: PolarisSample, keep_steps: int = 0) -> PolarisSample:
    """The sample with the ego's past marked unobserved (and zeroed as padding) except its last
    `keep_steps` steps; the present always stays."""
    if keep_steps < 0:
        raise ValueError(f"keep_steps must be >= 0, got {keep_steps}")
    out = sample.copy()
    hidden = slice(0, max(sample.agent_history_valid.shape[1] - 1 - keep_steps, 0))
    out.agent_history_valid[0, hidden] = False
    out.agent_history_xy[0, hidden] = 0.0
    out.agent_history_heading[0, hidden] = 0.0
    out.agent_history_velocity[0, hidden] = 0.0
    return out


def augment_sample(sample: PolarisSample, config: AugmentationConfig, rng: np.random.Generator) -> PolarisSample:
    """Draw and apply the configured counter-measures; returns a new sample, the input is untouched."""
    if rng.random() < config.perturb_probability:
        dx, dy = rng.uniform(-config.max_position_offset, config.max_position_offset, size=2)
        dyaw = rng.uniform(-config.max_heading_offset, config.max_heading_offset)
        scale = rng.uniform(1.0 - config.max_speed_fraction, 1.0 + config.max_speed_fraction)
        sample = perturb_ego(sample, float(dx), float(dy), float(dyaw), float(scale), config.perturb_history)
    if rng.random() < config.history_dropout_probability:
        sample = drop_ego_history(sample)
    return sample
