"""`PolarisPlanner`: the Polaris network as a nuPlan planner (`planner=polaris_planner`).

Per step: features (the shared extraction through `PolarisFeatureBuilder`), one forward pass, the
top-scoring mode of the last refinement stage, converted to an `InterpolatedTrajectory` of global
ego states that the experiment's controller (two-stage LQR in every official challenge) tracks.
`ego_history_steps=k` shows the network only the ego's last k past steps besides its present (0: the
present alone, the input that history-dropout training teaches, features.augment): a network that
extrapolates its own past drifts off the road in closed loop, where that past is its own small errors
(docs/planner.md). `None` (the default) keeps the whole history.

It never takes a simulation down. A failure while building features, running the network or
converting its output, or a non-finite output, is logged with the reason and answered with a safe
stopping trajectory (braking along the current heading); the report counts those steps. What cannot
work at all, a missing or unusable checkpoint, fails at construction with `CheckpointError` naming the
file and the problem, before any simulation starts.

Pickling keeps only the constructor arguments; the network is loaded again on first use after
unpickling (simulation logs pickle planners, and nuBoard must not need the checkpoint to read them).
"""

from __future__ import annotations

import functools
import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Dict, List, Optional, Tuple, Type

import numpy as np
import torch
from nuplan.common.actor_state.ego_state import EgoState
from nuplan.planning.simulation.observation.observation_type import DetectionsTracks, Observation
from nuplan.planning.simulation.planner.abstract_planner import (
    AbstractPlanner,
    PlannerInitialization,
    PlannerInput,
    PlannerReport,
)
from nuplan.planning.simulation.planner.planner_report import MLPlannerReport
from nuplan.planning.simulation.trajectory.abstract_trajectory import AbstractTrajectory
from nuplan.planning.simulation.trajectory.interpolated_trajectory import InterpolatedTrajectory

from polaris_planner.checkpoints import DEFAULT_CHECKPOINT, CheckpointError, PolarisCheckpoint, load_model
from polaris_planner.contract import PolarisSample
from polaris_planner.kernels.engine import InferenceEngine
from polaris_planner.model.outputs import PolarisOutput
from polaris_planner.nuplan.planning.simulation.planner.network_step import network_batch, top_mode_positions
from polaris_planner.nuplan.planning.simulation.planner.trajectory_conversion import (
    ConversionConfig,
    NonFiniteTrajectoryError,
    plan_to_states,
    stopping_states,
)
from polaris_planner.nuplan.planning.training.preprocessing.feature_builders.polaris_feature_builder import (
    PolarisFeatureBuilder,
)
from polaris_planner.nuplan.planning.training.preprocessing.feature_builders.scene import NuplanFeatureConfig
from polaris_planner.runtime import retain_freed_memory

logger = logging.getLogger(__name__)

# Distinct checkpoints (or devices) whose networks a process keeps loaded at the same time.
_SHARED_MODELS = 4


@dataclass(frozen=True)
class PolarisPlannerReport(MLPlannerReport):
    """The ML planner report plus conversion time and which steps fell back to a safe stop (1.0)."""

    conversion_runtimes: List[float]
    fallback_steps: List[float]


def resolve_device(requested: str) -> torch.device:
    """CPU unless CUDA is asked for; CUDA asked for but missing falls back to CPU with a warning."""
    device = torch.device(requested)
    if device.type == "cuda" and not torch.cuda.is_available():
        logger.warning("PolarisPlanner: device %r requested but CUDA is not available; running on CPU", requested)
        return torch.device("cpu")
    return device


@functools.lru_cache(maxsize=_SHARED_MODELS)
def _shared_model(
    path: str, modified_ns: int, device: str
) -> Tuple[torch.nn.Module, InferenceEngine, PolarisCheckpoint]:
    """One network (and its inference engine) per checkpoint file (and version of it) and device in a
    process. Building the engine builds the CPU kernels the first time on a machine (or loads them), so
    that this happens here, not inside the first step.

    The devkit builds one planner per scenario in the main process before running any of them, so
    without sharing a 1,000-scenario benchmark would hold 1,000 copies of the network. Inference does not
    change the network, so planners (and threads of one worker) can use the same one.
    """
    model, checkpoint = load_model(path, device)
    check_compatible(checkpoint)
    return model, InferenceEngine(model), checkpoint


def check_compatible(checkpoint: PolarisCheckpoint) -> None:
    """The recorded feature config must produce what the recorded network expects."""
    model, features = checkpoint.model_config, checkpoint.feature_config
    if features.history_length != model.history_steps or features.future_steps != model.future_steps:
        raise CheckpointError(
            f"{checkpoint.path}: its feature config gives {features.history_length} history / {features.future_steps} "
            f"future steps, its network expects {model.history_steps} / {model.future_steps}")


class PolarisPlanner(AbstractPlanner):
    """See the module docstring. `checkpoint_path=None` uses the checkpoint shipped with the package."""

    requires_scenario: bool = False

    def __init__(
        self,
        checkpoint_path: Optional[str] = None,
        device: str = "cpu",
        torch_threads: Optional[int] = None,
        map_refresh_distance: float = NuplanFeatureConfig.map_refresh_distance,
        conversion: Optional[Dict[str, Any]] = None,
        retain_freed_memory: bool = True,
        ego_history_steps: Optional[int] = None,
    ) -> None:
        self._configure(dict(
            checkpoint_path=checkpoint_path, device=device, torch_threads=torch_threads,
            map_refresh_distance=map_refresh_distance, conversion=dict(conversion or {}),
            retain_freed_memory=retain_freed_memory, ego_history_steps=ego_history_steps,
        ))
        self._load()  # fail now, with the checkpoint's problem, rather than at the first step

    # ------------------------------------------------------------------------------- lifecycle

    def _load(self) -> None:
        path = self.checkpoint_path
        modified = path.stat().st_mtime_ns if path.is_file() else -1  # loading names what is wrong otherwise
        model, engine, checkpoint = _shared_model(str(path.resolve()), modified, str(self.device))
        self._model = model
        self._engine = engine
        self._builder = PolarisFeatureBuilder(checkpoint.feature_config, self.nuplan_config)

    def _reset_stats(self) -> None:
        self._feature_runtimes: List[float] = []
        self._inference_runtimes: List[float] = []
        self._conversion_runtimes: List[float] = []
        self._fallback_steps: List[float] = []

    def _configure(self, arguments: Dict[str, Any]) -> None:
        """Everything but the network, from the constructor arguments (also what unpickling restores)."""
        self._arguments = arguments
        path = arguments["checkpoint_path"]
        self.checkpoint_path = Path(path) if path else DEFAULT_CHECKPOINT
        self.device = resolve_device(arguments["device"])
        self.torch_threads = arguments["torch_threads"]
        # Absent from planners pickled (into simulation logs) before the switch existed.
        self.retain_freed_memory = arguments.get("retain_freed_memory", True)
        self.ego_history_steps = arguments.get("ego_history_steps")
        if self.ego_history_steps is not None and int(self.ego_history_steps) < 0:
            raise ValueError(f"PolarisPlanner: ego_history_steps must be >= 0 or null, got {self.ego_history_steps}")
        self.conversion = ConversionConfig(**arguments["conversion"])
        self.nuplan_config = NuplanFeatureConfig(map_refresh_distance=arguments["map_refresh_distance"])
        self._model: Optional[torch.nn.Module] = None
        self._engine: Optional[InferenceEngine] = None
        self._builder: Optional[PolarisFeatureBuilder] = None
        self._initialization: Optional[PlannerInitialization] = None
        self._reset_stats()

    def __getstate__(self) -> Dict[str, Any]:
        return {"arguments": self._arguments}

    def __setstate__(self, state: Dict[str, Any]) -> None:
        self._configure(state["arguments"])

    def name(self) -> str:
        return self.__class__.__name__

    def observation_type(self) -> Type[Observation]:
        return DetectionsTracks  # type: ignore[return-value]

    def initialize(self, initialization: PlannerInitialization) -> None:
        if self.torch_threads:
            torch.set_num_threads(int(self.torch_threads))
        if self.retain_freed_memory and self.device.type == "cpu":
            retain_freed_memory()  # process-wide, like the thread count: see polaris_planner.runtime
        if self._model is None:
            self._load()
        self._initialization = initialization

    # ---------------------------------------------------------------------------------- steps

    def compute_planner_trajectory(self, current_input: PlannerInput) -> AbstractTrajectory:
        if self._initialization is None or self._engine is None or self._builder is None:
            raise RuntimeError("PolarisPlanner.compute_planner_trajectory called before initialize()")
        current: EgoState = current_input.history.current_state[0]
        started = time.perf_counter()
        try:
            sample = self._builder.get_features_from_simulation(current_input, self._initialization).sample()
            batch = network_batch(sample, self.ego_history_steps).to(self.device)
        except Exception as error:  # any feature failure: stop safely, keep the simulation alive
            self._feature_runtimes.append(time.perf_counter() - started)
            return self._fallback(current_input, current, "building features failed", error)
        features_done = time.perf_counter()
        self._feature_runtimes.append(features_done - started)
        try:
            with torch.inference_mode():
                network = self._read_output(self._engine(batch))
        except Exception as error:
            self._inference_runtimes.append(time.perf_counter() - features_done)
            return self._fallback(current_input, current, "the network failed", error)
        inference_done = time.perf_counter()
        self._inference_runtimes.append(inference_done - features_done)
        try:
            trajectory = InterpolatedTrajectory(self._plan_states(network, sample, current))
        except NonFiniteTrajectoryError as error:
            self._conversion_runtimes.append(time.perf_counter() - inference_done)
            return self._fallback(current_input, current, "non-finite network output", error)
        except Exception as error:
            self._conversion_runtimes.append(time.perf_counter() - inference_done)
            return self._fallback(current_input, current, "converting the plan failed", error)
        self._conversion_runtimes.append(time.perf_counter() - inference_done)
        self._fallback_steps.append(0.0)
        return trajectory

    def _read_output(self, output: PolarisOutput) -> Any:
        """What the conversion needs from the network's output: here the top mode's positions (F, 2)."""
        return top_mode_positions(output)

    def _plan_states(self, network: Any, sample: PolarisSample, current: EgoState) -> List[EgoState]:
        """The trajectory's states from `_read_output`'s result (the sample is what the network saw)."""
        return plan_to_states(network, current, self.conversion)

    def _fallback(self, current_input: PlannerInput, current: EgoState, reason: str,
                  error: Exception) -> AbstractTrajectory:
        """A safe stopping trajectory, with the reason logged (the first time in full)."""
        first = not any(self._fallback_steps)
        logger.warning("PolarisPlanner: %s at iteration %d (%s: %s); braking to a stop", reason,
                       current_input.iteration.index, type(error).__name__, error, exc_info=first)
        self._fallback_steps.append(1.0)
        return InterpolatedTrajectory(stopping_states(current, self._builder.features.future_steps, self.conversion))

    def generate_planner_report(self, clear_stats: bool = True) -> PlannerReport:
        report = PolarisPlannerReport(
            compute_trajectory_runtimes=list(self._compute_trajectory_runtimes),
            feature_building_runtimes=list(self._feature_runtimes),
            inference_runtimes=list(self._inference_runtimes),
            conversion_runtimes=list(self._conversion_runtimes),
            fallback_steps=list(self._fallback_steps),
        )
        if clear_stats:
            self._compute_trajectory_runtimes = []
            self._reset_stats()
        return report

    @property
    def fallback_count(self) -> int:
        """Steps answered with a safe stop since the last report."""
        return int(np.sum(self._fallback_steps))
