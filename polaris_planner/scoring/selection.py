"""Which mode to drive, given the scorer's verdicts and the network's mode probabilities."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from polaris_planner.scoring.score import ModeScores


@dataclass(frozen=True)
class Choice:
    """The mode to drive and whether any mode was acceptable (when none is, the planner brakes along
    this mode's path)."""

    index: int
    acceptable: bool


def network_rank(probabilities: np.ndarray, index: int) -> int:
    """The network's rank of mode `index` (0: its most likely mode)."""
    return int((np.asarray(probabilities) > probabilities[index]).sum())


def choose_mode(scores: ModeScores, probabilities: np.ndarray, probability_weight: float) -> Choice:
    """Highest `score + probability_weight * probability` among acceptable modes (score > 0).

    With a weight below the scorer's smallest step (a failed comfort term costs 2/16 = 0.125) the
    probability decides between modes the scorer rates alike and rarely overrides it; 0 is score only.
    When no mode is acceptable, the mode that fails last (then the likeliest) is the one to brake along.
    """
    probabilities = np.asarray(probabilities, dtype=np.float64)
    acceptable = scores.acceptable
    if acceptable.any():
        value = np.where(acceptable, scores.score + probability_weight * probabilities, -np.inf)
        index = int(np.argmax(value))
    else:
        index = int(np.lexsort((-probabilities, -scores.first_failure))[0])
    return Choice(index=index, acceptable=bool(acceptable.any()))
