"""Scene snapshot -> the network's input contract: one feature extraction for every front door.

See docs/features.md. The feature cache (`polaris_planner.features.cache`) is imported separately.
"""

from polaris_planner.features.augment import augment_sample, drop_ego_history, perturb_ego
from polaris_planner.features.builder import build_sample
from polaris_planner.features.config import AugmentationConfig, FeatureConfig
from polaris_planner.features.from_scenario import snapshot_from_scenario, snapshot_map
from polaris_planner.features.map_element import MapElement, SnapshotError
from polaris_planner.features.map_index import MapIndex
from polaris_planner.features.map_window import MapFetcher, MapWindow
from polaris_planner.features.snapshot import AgentHistories, EgoHistory, Futures, SceneSnapshot, SnapshotMap

__all__ = [
    "AgentHistories",
    "AugmentationConfig",
    "EgoHistory",
    "FeatureConfig",
    "Futures",
    "MapElement",
    "MapFetcher",
    "MapIndex",
    "MapWindow",
    "SceneSnapshot",
    "SnapshotError",
    "SnapshotMap",
    "augment_sample",
    "build_sample",
    "drop_ego_history",
    "perturb_ego",
    "snapshot_from_scenario",
    "snapshot_map",
]
