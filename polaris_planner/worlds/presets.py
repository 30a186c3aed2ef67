"""Named world configurations: the default worlds, and the recommended training mix that covers what
recorded logs look like (docs/worlds.md, "Log realism")."""

from __future__ import annotations

from typing import Dict, Tuple

from polaris_planner.worlds.config import PerceptionConfig, RealismConfig, WorldConfig

# Half of the scenarios get each property (drawn independently), so the mix keeps plenty of worlds
# with speed limits and light states, while every combination of the properties occurs.
REAL_LOG_SHARE = 0.5
# Track imperfections of the mix: 5 mm of box noise gives the 1-3 cm second differences of the
# Argoverse 2 scenario's tracks (scripts/feature_stats.py, agent_jitter_m), 0.05 dropouts per track
# and second, and a 90 m sensing range, so that tracks appear and vanish.
REAL_LOG_PERCEPTION = PerceptionConfig(position_noise=0.005, heading_noise=0.005, velocity_noise=0.05,
                                       dropout_rate=0.05, perception_range=90.0)

PRESETS: Dict[str, WorldConfig] = {
    "default": WorldConfig(),
    "real-logs": WorldConfig(
        perception=REAL_LOG_PERCEPTION,
        realism=RealismConfig(
            unknown_speed_limit_share=REAL_LOG_SHARE,
            hidden_light_share=REAL_LOG_SHARE,
            resample_share=REAL_LOG_SHARE,
            split_share=REAL_LOG_SHARE,
            width_variation_share=REAL_LOG_SHARE,
            clutter_share=REAL_LOG_SHARE,
            crowd_share=REAL_LOG_SHARE,
            short_track_share=REAL_LOG_SHARE,
        ),
    ),
}
PRESET_NAMES: Tuple[str, ...] = tuple(PRESETS)


def world_preset(name: str) -> WorldConfig:
    """The `WorldConfig` of a preset; a clear error naming the known ones otherwise."""
    if name not in PRESETS:
        raise ValueError(f"unknown world preset {name!r}; known: {', '.join(PRESET_NAMES)}")
    return PRESETS[name]
