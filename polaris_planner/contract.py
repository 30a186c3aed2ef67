"""The network's input contract: one sample (numpy) and one padded batch (torch).

Every front door (the nuPlan feature builder and planner, devkit-free training, the demo, Argoverse 2)
fills `PolarisSample`; `collate` pads samples into a `PolarisBatch`. The network never sees anything
else, so the version below must change whenever a field, a shape or a meaning changes, and checkpoints
record it.

Frame: every position, heading and velocity is expressed in the frame of the ego (nuPlan: the ego's
rear axle at the current step) or focal agent (Argoverse 2: its current position and heading), in
float32, AFTER converting from global coordinates in float64. Polar coordinates (r, theta) are taken
about that origin; the network converts with `polaris_planner.geometry` (one implementation, so the
Cartesian ablation reads the very same data).

Agents: index 0 is always the ego / focal agent. History steps run oldest first; the last history
step is the current one. Map elements are resampled polylines (lane or lane-connector segments,
crosswalk outlines) with fixed points per element.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum
from typing import Dict, Mapping, Sequence, Tuple

import numpy as np
import torch

CONTRACT_VERSION = 1


class AgentType(IntEnum):
    """Actor categories (4, as in the paper's actor-type embedding)."""

    VEHICLE = 0
    PEDESTRIAN = 1
    CYCLIST = 2
    OTHER = 3  # static objects, unknown movers


class MapElementType(IntEnum):
    """Map element categories (3, as in the paper's lane-type embedding)."""

    LANE = 0
    LANE_CONNECTOR = 1
    CROSSWALK = 2


class TrafficLightState(IntEnum):
    """Per-element traffic-light state; UNKNOWN also means 'not controlled'."""

    UNKNOWN = 0
    GREEN = 1
    YELLOW = 2
    RED = 3


@dataclass(frozen=True)
class FieldSpec:
    """Shape (symbolic dims), dtype and padding value of one contract field."""

    dims: Tuple[str, ...]
    dtype: np.dtype
    pad: float | int | bool
    doc: str


# A: agents (ego/focal first), T: history steps, F: future steps, M: map elements, P: points per element.
FIELDS: Dict[str, FieldSpec] = {
    "agent_history_xy": FieldSpec(("A", "T", 2), np.dtype(np.float32), 0.0, "positions (m), oldest first"),
    "agent_history_heading": FieldSpec(("A", "T"), np.dtype(np.float32), 0.0, "headings (rad)"),
    "agent_history_velocity": FieldSpec(("A", "T", 2), np.dtype(np.float32), 0.0, "velocities (m/s)"),
    "agent_history_valid": FieldSpec(("A", "T"), np.dtype(np.bool_), False, "observed at that step"),
    "agent_type": FieldSpec(("A",), np.dtype(np.int64), int(AgentType.OTHER), "AgentType"),
    "agent_size": FieldSpec(("A", 2), np.dtype(np.float32), 0.0, "box length, width (m)"),
    "agent_keypoint_xy": FieldSpec(("A", 2), np.dtype(np.float32), 0.0, "token keypoint: last observed position"),
    "agent_keypoint_heading": FieldSpec(("A",), np.dtype(np.float32), 0.0, "token heading at the keypoint"),
    "agent_valid": FieldSpec(("A",), np.dtype(np.bool_), False, "token exists (False = padding)"),
    "map_points_xy": FieldSpec(("M", "P", 2), np.dtype(np.float32), 0.0, "resampled polyline points (m)"),
    "map_points_valid": FieldSpec(("M", "P"), np.dtype(np.bool_), False, "point exists"),
    "map_type": FieldSpec(("M",), np.dtype(np.int64), int(MapElementType.LANE), "MapElementType"),
    "map_on_route": FieldSpec(("M",), np.dtype(np.bool_), False, "element belongs to the ego route"),
    "map_speed_limit": FieldSpec(("M",), np.dtype(np.float32), 0.0, "speed limit (m/s), 0 where unknown"),
    "map_has_speed_limit": FieldSpec(("M",), np.dtype(np.bool_), False, "speed limit is known"),
    "map_traffic_light": FieldSpec(("M",), np.dtype(np.int64), int(TrafficLightState.UNKNOWN), "TrafficLightState"),
    "map_keypoint_xy": FieldSpec(("M", 2), np.dtype(np.float32), 0.0, "token keypoint: polyline mid point"),
    "map_keypoint_heading": FieldSpec(("M",), np.dtype(np.float32), 0.0, "polyline direction at the keypoint"),
    "map_valid": FieldSpec(("M",), np.dtype(np.bool_), False, "token exists (False = padding)"),
    "target_xy": FieldSpec(("A", "F", 2), np.dtype(np.float32), 0.0, "future positions (m)"),
    "target_heading": FieldSpec(("A", "F"), np.dtype(np.float32), 0.0, "future headings (rad)"),
    "target_valid": FieldSpec(("A", "F"), np.dtype(np.bool_), False, "future step observed"),
    "agent_scored": FieldSpec(("A",), np.dtype(np.bool_), False, "agent counts in multi-agent metrics"),
}

# Dimensions that may differ between samples and are padded by `collate`.
PADDED_DIMS = ("A", "M")


class ContractError(ValueError):
    """A sample or batch does not follow the input contract; the message names the field."""


@dataclass
class PolarisSample:
    """One scene in the ego/focal frame, unbatched, as numpy arrays (see `FIELDS`)."""

    agent_history_xy: np.ndarray
    agent_history_heading: np.ndarray
    agent_history_velocity: np.ndarray
    agent_history_valid: np.ndarray
    agent_type: np.ndarray
    agent_size: np.ndarray
    agent_keypoint_xy: np.ndarray
    agent_keypoint_heading: np.ndarray
    agent_valid: np.ndarray
    map_points_xy: np.ndarray
    map_points_valid: np.ndarray
    map_type: np.ndarray
    map_on_route: np.ndarray
    map_speed_limit: np.ndarray
    map_has_speed_limit: np.ndarray
    map_traffic_light: np.ndarray
    map_keypoint_xy: np.ndarray
    map_keypoint_heading: np.ndarray
    map_valid: np.ndarray
    target_xy: np.ndarray
    target_heading: np.ndarray
    target_valid: np.ndarray
    agent_scored: np.ndarray

    def dims(self) -> Dict[str, int]:
        """Sizes of the symbolic dimensions, checked for consistency."""
        return validate_arrays(self.as_dict(), batched=False)

    def as_dict(self) -> Dict[str, np.ndarray]:
        return {name: getattr(self, name) for name in FIELDS}

    def copy(self) -> "PolarisSample":
        """A deep copy: augmentations and probes change the copy's arrays, never the cached sample's."""
        return PolarisSample(**{name: array.copy() for name, array in self.as_dict().items()})


@dataclass
class PolarisBatch:
    """A padded batch of samples as torch tensors; every field gains a leading batch dimension."""

    agent_history_xy: torch.Tensor
    agent_history_heading: torch.Tensor
    agent_history_velocity: torch.Tensor
    agent_history_valid: torch.Tensor
    agent_type: torch.Tensor
    agent_size: torch.Tensor
    agent_keypoint_xy: torch.Tensor
    agent_keypoint_heading: torch.Tensor
    agent_valid: torch.Tensor
    map_points_xy: torch.Tensor
    map_points_valid: torch.Tensor
    map_type: torch.Tensor
    map_on_route: torch.Tensor
    map_speed_limit: torch.Tensor
    map_has_speed_limit: torch.Tensor
    map_traffic_light: torch.Tensor
    map_keypoint_xy: torch.Tensor
    map_keypoint_heading: torch.Tensor
    map_valid: torch.Tensor
    target_xy: torch.Tensor
    target_heading: torch.Tensor
    target_valid: torch.Tensor
    agent_scored: torch.Tensor

    @property
    def batch_size(self) -> int:
        return int(self.agent_valid.shape[0])

    def as_dict(self) -> Dict[str, torch.Tensor]:
        return {name: getattr(self, name) for name in FIELDS}

    def to(self, device: torch.device | str) -> "PolarisBatch":
        return PolarisBatch(**{k: v.to(device) for k, v in self.as_dict().items()})

    def dims(self) -> Dict[str, int]:
        return validate_arrays(self.as_dict(), batched=True)

    def select(self, index: Sequence[int] | torch.Tensor) -> "PolarisBatch":
        """Sub-batch by sample indices (keeps padding)."""
        return PolarisBatch(**{k: v[index] for k, v in self.as_dict().items()})


def validate_arrays(arrays: Mapping[str, np.ndarray | torch.Tensor], batched: bool) -> Dict[str, int]:
    """Check presence, rank, dtype and dimension consistency of every field; return the dim sizes."""
    missing = [name for name in FIELDS if name not in arrays]
    if missing:
        raise ContractError(f"missing fields: {', '.join(missing)}")
    sizes: Dict[str, int] = {}
    for name, spec in FIELDS.items():
        value = arrays[name]
        shape = tuple(value.shape)
        dims: Tuple[str | int, ...] = (("B",) if batched else ()) + spec.dims
        if len(shape) != len(dims):
            raise ContractError(f"{name}: expected dims {dims}, got shape {shape}")
        actual_dtype = _numpy_dtype(value)
        if actual_dtype != spec.dtype:
            raise ContractError(f"{name}: expected dtype {spec.dtype}, got {actual_dtype}")
        for dim, size in zip(dims, shape):
            if isinstance(dim, int):
                if size != dim:
                    raise ContractError(f"{name}: dimension must be {dim}, got {size} (shape {shape})")
            elif sizes.setdefault(dim, size) != size:
                raise ContractError(f"{name}: dimension {dim} is {size}, elsewhere {sizes[dim]}")
    if sizes.get("A", 0) < 1:
        raise ContractError("a sample needs at least the ego/focal agent (A >= 1)")
    return sizes


def _numpy_dtype(value: np.ndarray | torch.Tensor) -> np.dtype:
    if isinstance(value, torch.Tensor):
        return np.dtype(torch.empty(0, dtype=value.dtype).numpy().dtype)
    return np.dtype(value.dtype)


def empty_sample(num_agents: int, num_map: int, history: int, future: int, points: int) -> PolarisSample:
    """A sample filled with padding values: the starting point of every feature builder."""
    sizes = {"A": num_agents, "M": num_map, "T": history, "F": future, "P": points}
    arrays = {}
    for name, spec in FIELDS.items():
        shape = tuple(sizes[d] if isinstance(d, str) else d for d in spec.dims)
        arrays[name] = np.full(shape, spec.pad, dtype=spec.dtype)
    return PolarisSample(**arrays)


def collate(samples: Sequence[PolarisSample]) -> PolarisBatch:
    """Pad samples to the largest agent and map-element counts and stack them into a batch."""
    if not samples:
        raise ContractError("cannot collate an empty list of samples")
    all_dims = [s.dims() for s in samples]
    for key in ("T", "F", "P"):
        values = {d.get(key) for d in all_dims}
        if len(values) > 1:
            raise ContractError(f"samples disagree on dimension {key}: {sorted(values)}")
    target = {key: max(d[key] for d in all_dims) for key in PADDED_DIMS}
    out: Dict[str, torch.Tensor] = {}
    for name, spec in FIELDS.items():
        padded = [_pad_to(getattr(s, name), spec, target) for s in samples]
        out[name] = torch.from_numpy(np.stack(padded, axis=0))
    return PolarisBatch(**out)


def _pad_to(array: np.ndarray, spec: FieldSpec, target: Mapping[str, int]) -> np.ndarray:
    widths = []
    for dim, size in zip(spec.dims, array.shape):
        widths.append((0, target[dim] - size) if dim in target else (0, 0))
    if all(w == (0, 0) for w in widths):
        return array
    return np.pad(array, widths, mode="constant", constant_values=spec.pad)


def sample_from_dict(arrays: Mapping[str, np.ndarray]) -> PolarisSample:
    """Build and validate a sample from a mapping (e.g. a cache file); unknown or missing keys are errors."""
    unknown = sorted(set(arrays) - set(FIELDS))
    if unknown:
        raise ContractError(f"unknown fields: {', '.join(unknown)}")
    validate_arrays(arrays, batched=False)
    return PolarisSample(**{name: np.asarray(arrays[name]) for name in FIELDS})
