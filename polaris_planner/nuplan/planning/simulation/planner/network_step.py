"""The devkit-free part of a `PolarisPlanner` step: the network's input from a built sample, and the
top mode it drives.

`PolarisPlanner` (inside the devkit) and the closed-loop data loop (`polaris_planner.closed_loop`,
without it) call these, so both drive the network's output the same way; nothing here imports nuplan.
"""

from __future__ import annotations

from typing import Optional

import numpy as np

from polaris_planner.contract import PolarisBatch, PolarisSample, collate
from polaris_planner.features.augment import drop_ego_history
from polaris_planner.model.outputs import PolarisOutput


def network_batch(sample: PolarisSample, ego_history_steps: Optional[int] = None) -> PolarisBatch:
    """A batch of one sample, the ego's past hidden beyond its last `ego_history_steps` steps (None: all)."""
    if ego_history_steps is not None:
        sample = drop_ego_history(sample, int(ego_history_steps))
    return collate([sample])


def top_mode_positions(output: PolarisOutput) -> np.ndarray:
    """The top mode of the last refinement stage, ego-frame positions (F, 2), of a batch of one."""
    return output.top_mode().cartesian[0].float().cpu().numpy()
