"""Ensembling as in the paper's appendix: pool every member's modes, k-means them into 6 clusters,
output each cluster's mean trajectory with the cluster's probability.

Members are submission files (global coordinates), so checkpoints can be run anywhere and combined
later; k-means is invariant to the frame. For one scenario the N = members x K pooled worlds are
clustered on their endpoints (every track's last point, concatenated: for the single-agent case the
focal endpoint), weighted by their probabilities (each member's normalised probabilities divided by
the number of members), as the published ensembling does. A cluster's world is the plain mean of its
members' trajectories; its probability is its share of the pooled weight.

The clustering is a small weighted k-means (k-means++ seeding, several restarts, Lloyd iterations)
in numpy rather than scikit-learn's: 42 points in a few dimensions need no compiled dependency, and a
seeded implementation of our own is deterministic across library versions. Tests compare its
objective with scikit-learn's where that is installed.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, List, Sequence, Tuple

import numpy as np
from tqdm import tqdm

from polaris_planner.av2.submission import ScenarioPrediction, SubmissionError, read_submission, write_submission

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class EnsembleConfig:
    num_clusters: int = 6  # the challenge's K
    restarts: int = 10
    max_iterations: int = 100
    tolerance: float = 1e-9  # stop when the weighted inertia improves less than this
    seed: int = 0

    def __post_init__(self) -> None:
        if self.num_clusters < 1 or self.restarts < 1 or self.max_iterations < 1:
            raise ValueError("num_clusters, restarts and max_iterations must be positive")


@dataclass
class KMeansResult:
    centers: np.ndarray  # (C, D)
    labels: np.ndarray  # (N,)
    inertia: float  # sum of weight * squared distance to the assigned centre


def weighted_kmeans(points: np.ndarray, weights: np.ndarray, config: EnsembleConfig = EnsembleConfig()) -> KMeansResult:
    """Weighted k-means of (N, D) points into config.num_clusters NON-EMPTY clusters (N >= clusters).

    Identical points may be split between clusters when there are fewer distinct points than
    clusters, so every cluster always has at least one member.
    """
    points = np.asarray(points, dtype=np.float64)
    weights = np.asarray(weights, dtype=np.float64)
    n, c = len(points), config.num_clusters
    if points.ndim != 2 or weights.shape != (n,):
        raise ValueError(f"expected (N, D) points and (N,) weights, got {points.shape} and {weights.shape}")
    if n < c:
        raise ValueError(f"{n} points cannot form {c} non-empty clusters")
    if np.any(weights < 0) or weights.sum() <= 0:
        raise ValueError("weights must be non-negative with a positive sum")
    rng = np.random.default_rng(config.seed)
    best: KMeansResult | None = None
    for _ in range(config.restarts):
        result = _lloyd(points, weights, _kmeans_plus_plus(points, weights, c, rng), config)
        if best is None or result.inertia < best.inertia - 1e-12:
            best = result
    assert best is not None
    return best


def _kmeans_plus_plus(points: np.ndarray, weights: np.ndarray, c: int, rng: np.random.Generator) -> np.ndarray:
    """Initial centres: the first drawn by weight, each next by weight * squared distance to the nearest."""
    chosen = [int(rng.choice(len(points), p=weights / weights.sum()))]
    nearest = np.sum((points - points[chosen[0]]) ** 2, axis=1)
    for _ in range(1, c):
        score = weights * nearest
        if score.sum() <= 0:  # fewer distinct points than clusters: reuse points, any order
            remaining = np.setdiff1d(np.arange(len(points)), chosen)
            chosen.append(int(remaining[0]))
        else:
            chosen.append(int(rng.choice(len(points), p=score / score.sum())))
        nearest = np.minimum(nearest, np.sum((points - points[chosen[-1]]) ** 2, axis=1))
    return points[chosen].copy()


def _lloyd(points: np.ndarray, weights: np.ndarray, centers: np.ndarray, config: EnsembleConfig) -> KMeansResult:
    previous = np.inf
    for _ in range(config.max_iterations):
        distances = np.sum((points[:, None] - centers[None]) ** 2, axis=-1)  # (N, C)
        labels = _fill_empty(np.argmin(distances, axis=1), distances, len(centers))
        for cluster in range(len(centers)):
            members = labels == cluster
            w = weights[members]
            centers[cluster] = (
                np.average(points[members], axis=0, weights=w) if w.sum() > 0 else points[members].mean(axis=0)
            )
        inertia = float(np.sum(weights * np.sum((points - centers[labels]) ** 2, axis=1)))
        if previous - inertia <= config.tolerance:
            break
        previous = inertia
    return KMeansResult(centers=centers, labels=labels, inertia=inertia)


def _fill_empty(labels: np.ndarray, distances: np.ndarray, c: int) -> np.ndarray:
    """Give every empty cluster the point farthest from its centre among clusters with > 1 member."""
    labels = labels.copy()
    for cluster in range(c):
        if np.any(labels == cluster):
            continue
        sizes = np.bincount(labels, minlength=c)
        movable = np.flatnonzero(sizes[labels] > 1)
        own = distances[movable, labels[movable]]
        labels[movable[np.argmax(own)]] = cluster
    return labels


def ensemble_worlds(
    trajectories: np.ndarray, probabilities: np.ndarray, config: EnsembleConfig = EnsembleConfig()
) -> Tuple[np.ndarray, np.ndarray]:
    """Pooled worlds (N, M, F, 2) with weights (N,) -> (C, M, F, 2) cluster means, (C,) probabilities."""
    trajectories = np.asarray(trajectories, dtype=np.float64)
    if trajectories.ndim != 4:
        raise ValueError(f"expected (N, M, F, 2) pooled worlds, got shape {trajectories.shape}")
    endpoints = trajectories[:, :, -1, :].reshape(len(trajectories), -1)
    result = weighted_kmeans(endpoints, probabilities, config)
    weights = np.asarray(probabilities, dtype=np.float64)
    worlds, mass = [], []
    for cluster in range(config.num_clusters):
        members = result.labels == cluster
        worlds.append(trajectories[members].mean(axis=0))
        mass.append(weights[members].sum())
    mass_array = np.asarray(mass)
    order = np.argsort(-mass_array, kind="stable")  # likeliest world first
    return np.stack(worlds)[order], mass_array[order] / mass_array.sum()


def ensemble_predictions(
    members: Sequence[ScenarioPrediction], config: EnsembleConfig = EnsembleConfig()
) -> ScenarioPrediction:
    """One scenario's predictions from several models -> their ensemble."""
    first = members[0]
    for other in members[1:]:
        if other.track_ids != first.track_ids:
            raise SubmissionError(
                f"scenario {first.scenario_id}: members predict different tracks {first.track_ids} vs {other.track_ids}"
            )
    pooled = np.concatenate([m.trajectories for m in members], axis=0)
    weights = np.concatenate([np.asarray(m.probabilities) / np.sum(m.probabilities) for m in members]) / len(members)
    worlds, probabilities = ensemble_worlds(pooled, weights, config)
    return ScenarioPrediction(first.scenario_id, list(first.track_ids), worlds, probabilities)


def ensemble_submissions(
    inputs: Sequence[Path | str], output: Path | str, config: EnsembleConfig = EnsembleConfig()
) -> Path:
    """Ensemble submission files scenario by scenario (every file must cover the same scenarios)."""
    if len(inputs) < 2:
        raise SubmissionError("ensembling needs at least two submission files")
    tables: List[Dict[str, ScenarioPrediction]] = [read_submission(path) for path in inputs]
    scenarios = set(tables[0])
    for path, table in zip(inputs[1:], tables[1:]):
        if set(table) != scenarios:
            missing = sorted(scenarios ^ set(table))[:5]
            raise SubmissionError(f"{path} covers other scenarios than {inputs[0]} (e.g. {missing})")
    combined = [
        ensemble_predictions([table[s] for table in tables], config)
        for s in tqdm(sorted(scenarios), desc="ensembling", unit="scenario")
    ]
    logger.info("ensembled %d scenarios from %d members", len(combined), len(inputs))
    return write_submission(combined, output)
