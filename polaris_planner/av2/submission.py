"""Argoverse 2 challenge submission files: write and read the official parquet layout.

The evaluation server reads one parquet table with one row per (scenario, track, mode):
  scenario_id (string), track_id (string), probability (double),
  predicted_trajectory_x, predicted_trajectory_y (lists of 60 doubles, global coordinates).
In the current multi-world format every track of a scenario carries the same K world probabilities
(one per row index k); the single-agent format is the special case of one (focal) track, whose K
probabilities sum to 1. Probabilities are normalised here before writing. The official loader sorts a
scenario's rows by descending probability; our reader keeps the file order (we write worlds in order),
which is the same worlds with the same trajectories.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Dict, Iterable, List

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from polaris_planner.time_sampling import AV2_FUTURE

PREDICTION_STEPS = AV2_FUTURE.num_steps  # AV2_SCENARIO_PRED_TIMESTEPS (60)
COLUMNS = ("scenario_id", "track_id", "probability", "predicted_trajectory_x", "predicted_trajectory_y")
_SCHEMA = pa.schema([
    ("scenario_id", pa.string()),
    ("track_id", pa.string()),
    ("probability", pa.float64()),
    ("predicted_trajectory_x", pa.list_(pa.float64())),
    ("predicted_trajectory_y", pa.list_(pa.float64())),
])
PROBABILITY_TOLERANCE = 1e-6


class SubmissionError(ValueError):
    """A prediction or a submission file does not follow the challenge format; names what is wrong."""


@dataclass
class ScenarioPrediction:
    """K worlds for the tracks of one scenario, global coordinates: trajectories (K, M, 60, 2), one
    probability per world (K,) summing to 1. Single-agent: M = 1, the focal track."""

    scenario_id: str
    track_ids: List[str]
    trajectories: np.ndarray
    probabilities: np.ndarray

    def validate(self) -> None:
        traj, probs = np.asarray(self.trajectories), np.asarray(self.probabilities)
        where = f"scenario {self.scenario_id}"
        if traj.ndim != 4 or traj.shape[2:] != (PREDICTION_STEPS, 2):
            raise SubmissionError(f"{where}: trajectories must be (K, M, {PREDICTION_STEPS}, 2), got {traj.shape}")
        if traj.shape[1] != len(self.track_ids) or len(set(self.track_ids)) != len(self.track_ids):
            raise SubmissionError(f"{where}: {traj.shape[1]} trajectories per world for track ids {self.track_ids}")
        if probs.shape != (traj.shape[0],):
            raise SubmissionError(f"{where}: {traj.shape[0]} worlds but probabilities of shape {probs.shape}")
        if not np.all(np.isfinite(traj)):
            raise SubmissionError(f"{where}: trajectories contain NaN or infinity")
        if np.any(probs < 0) or not np.all(np.isfinite(probs)):
            raise SubmissionError(f"{where}: probabilities must be finite and non-negative")
        if abs(float(probs.sum()) - 1.0) > PROBABILITY_TOLERANCE:
            raise SubmissionError(f"{where}: probabilities sum to {probs.sum():.8f}, not 1")


def normalized(prediction: ScenarioPrediction) -> ScenarioPrediction:
    """The same prediction with probabilities divided by their sum (which must be positive)."""
    probs = np.asarray(prediction.probabilities, dtype=np.float64)
    total = float(probs.sum())
    if not np.isfinite(total) or total <= 0 or np.any(probs < 0):
        raise SubmissionError(f"scenario {prediction.scenario_id}: cannot normalise probabilities {probs}")
    return ScenarioPrediction(prediction.scenario_id, list(prediction.track_ids),
                              np.asarray(prediction.trajectories, dtype=np.float64), probs / total)


def write_submission(predictions: Iterable[ScenarioPrediction], path: Path | str) -> Path:
    """Normalise, validate and write predictions as one challenge parquet file (atomically)."""
    columns: Dict[str, list] = {name: [] for name in COLUMNS}
    seen = set()
    for raw in predictions:
        prediction = normalized(raw)
        prediction.validate()
        if prediction.scenario_id in seen:
            raise SubmissionError(f"scenario {prediction.scenario_id} is predicted twice")
        seen.add(prediction.scenario_id)
        for world, probability in enumerate(prediction.probabilities):
            for track, track_id in enumerate(prediction.track_ids):
                columns["scenario_id"].append(prediction.scenario_id)
                columns["track_id"].append(str(track_id))
                columns["probability"].append(float(probability))
                columns["predicted_trajectory_x"].append(prediction.trajectories[world, track, :, 0])
                columns["predicted_trajectory_y"].append(prediction.trajectories[world, track, :, 1])
    if not seen:
        raise SubmissionError("no predictions to write")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    table = pa.Table.from_pydict(columns, schema=_SCHEMA)
    tmp = path.with_name(path.name + ".tmp")
    pq.write_table(table, tmp)
    tmp.replace(path)
    return path


def read_submission(path: Path | str) -> Dict[str, ScenarioPrediction]:
    """Read and validate a submission file -> predictions by scenario id (tracks in file order)."""
    path = Path(path)
    try:
        table = pq.read_table(path, columns=list(COLUMNS))
    except FileNotFoundError:
        raise SubmissionError(f"{path}: file not found") from None
    except (OSError, ValueError, KeyError, pa.ArrowException) as error:
        raise SubmissionError(f"{path}: not a submission table ({error})") from None
    scenario_ids = [str(v) for v in table.column("scenario_id").to_pylist()]
    track_ids = [str(v) for v in table.column("track_id").to_pylist()]
    probabilities = table.column("probability").to_numpy().astype(np.float64)
    xs = _fixed_lists(table.column("predicted_trajectory_x"), path)
    ys = _fixed_lists(table.column("predicted_trajectory_y"), path)
    rows: Dict[str, Dict[str, List[int]]] = {}
    for index, (scenario_id, track_id) in enumerate(zip(scenario_ids, track_ids)):
        rows.setdefault(scenario_id, {}).setdefault(track_id, []).append(index)
    return {
        scenario_id: _scenario_from_rows(scenario_id, tracks, probabilities, np.stack([xs, ys], axis=-1), path)
        for scenario_id, tracks in rows.items()
    }


def _fixed_lists(column: pa.ChunkedArray, path: Path) -> np.ndarray:
    """A list<double> column of PREDICTION_STEPS values per row -> (rows, PREDICTION_STEPS)."""
    values = column.combine_chunks()
    lengths = values.value_lengths().to_numpy(zero_copy_only=False)
    if np.any(lengths != PREDICTION_STEPS):
        row = int(np.flatnonzero(lengths != PREDICTION_STEPS)[0])
        raise SubmissionError(f"{path}: row {row} has a trajectory of {lengths[row]} steps, not {PREDICTION_STEPS}")
    flat = values.flatten().to_numpy(zero_copy_only=False).astype(np.float64)
    return flat.reshape(len(lengths), PREDICTION_STEPS)


def _scenario_from_rows(
    scenario_id: str, tracks: Dict[str, List[int]], probabilities: np.ndarray, xy: np.ndarray, path: Path,
) -> ScenarioPrediction:
    where = f"{path}: scenario {scenario_id}"
    counts = {len(r) for r in tracks.values()}
    if len(counts) != 1:
        raise SubmissionError(f"{where}: tracks have different numbers of worlds {sorted(counts)}")
    per_track = [probabilities[r] for r in tracks.values()]
    if any(not np.allclose(p, per_track[0], atol=PROBABILITY_TOLERANCE) for p in per_track[1:]):
        raise SubmissionError(f"{where}: tracks disagree on the world probabilities")
    trajectories = np.stack([xy[r] for r in tracks.values()], axis=1)  # (K, M, 60, 2)
    prediction = ScenarioPrediction(scenario_id, list(tracks), trajectories, per_track[0])
    try:
        prediction.validate()
    except SubmissionError as error:
        raise SubmissionError(f"{path}: {error}") from None
    return prediction
