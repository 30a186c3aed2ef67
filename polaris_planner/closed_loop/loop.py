"""The closed-loop data loop (`polaris-planner dagger`): roll out, label, grow the data set, train, export.

Iteration i (1-based) with the current weights W (the init checkpoint for i = 1):
1. rollouts: W drives every scenario of `data_dir` in closed loop (`rollout.drive`), each step driven by
   the expert's plan instead with probability beta_i = beta * beta_decay^(i - 1);
2. labels: every `label_stride` rows, the visited state becomes a training scenario labelled by the
   expert (`samples`), under RUN/iter_NNN/samples;
3. training from W (`training.train.train`) on every labelled sample of iterations 1..i mixed with
   logged scenarios of `data_dir` (`logged_share` of the samples), RUN/iter_NNN/train;
4. validation: the new weights drive every scenario of `val_dir` (never trained on, beta 0), scored
   with the structure of nuPlan's NR-CLS (`score`), beside open-loop minFDE1 (`evaluation`); the curve
   (iteration 0 is W of iteration 1) goes to RUN/curve.json and RUN/curve.png;
5. export: the new weights, float16, atomically over `export_path`, with their lineage in the
   checkpoint's metadata (init checkpoint and its hash, settings, command, data seeds, iterations).

Every phase writes what it produced before the next starts (per-scenario rollout records as they
finish, then RUN/iter_NNN/rollout.json, then RUN/iter_NNN/manifest.json once the iteration is
complete), so a killed run started again with the same settings resumes where it stopped: finished
rollouts are kept, an unfinished training is started again from the same weights (it is seeded, so it
gives the same result), finished iterations are skipped.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence, Tuple

import numpy as np

from polaris_planner.checkpoints import load_checkpoint, load_model, save_checkpoint
from polaris_planner.closed_loop.rollout import RolloutConfig
from polaris_planner.closed_loop.tasks import RolloutTask, file_sha256, read_json, run_rollouts, write_json
from polaris_planner.evaluation.evaluate import POLARIS, EvaluationConfig, evaluate_files
from polaris_planner.evaluation.frames import scenario_files
from polaris_planner.features.cache import SamplingConfig, load_scenario_file
from polaris_planner.features.config import AugmentationConfig, FeatureConfig
from polaris_planner.training.train import TrainRunConfig, train

logger = logging.getLogger(__name__)

SETTINGS_FILE = "settings.json"
CURVE_JSON, CURVE_PNG = "curve.json", "curve.png"
ROLLOUT_MANIFEST, ITERATION_MANIFEST, VALIDATION_FILE = "rollout.json", "manifest.json", "validation.json"
# Settings that may change between a run and its resumption (they do not change any result).
RESUMABLE = ("iterations", "workers", "progress", "export_path", "command")


@dataclass
class DaggerConfig:
    """One closed-loop data-loop run; the CLI fills it, tests build it directly."""

    data_dir: Path
    val_dir: Path
    out_dir: Path
    init_checkpoint: Path
    export_path: Optional[Path] = None  # default: <out_dir>/polaris_dagger.pt
    iterations: int = 1
    beta: float = 0.5  # chance that the expert drives a step in iteration 1
    beta_decay: float = 0.5  # beta_i = beta * beta_decay^(i - 1)
    label_stride: int = 10  # rows between labelled states (1 s, as the logs are sampled)
    max_rollout_steps: int = 150  # nuPlan's 15 s
    ego_history_steps: Optional[int] = None  # as PolarisPlanner's setting of the same name
    logged_share: float = 0.5  # share of the training samples that come from the logs
    epochs: int = 2
    warmup_epochs: int = 0
    batch_size: int = 16
    lr: float = 1e-4
    max_steps: int = -1  # per iteration's training; -1: the epochs' steps
    val_fraction: float = 0.1  # of the training mix, for the trainer's best-checkpoint choice
    augmentation: AugmentationConfig = field(default_factory=AugmentationConfig)
    seed: int = 0
    workers: int = 0  # rollout processes (one torch thread each); 0: in this process
    progress: bool = True
    command: str = ""  # the command line that started the run, recorded in the lineage

    def __post_init__(self) -> None:
        self.data_dir, self.val_dir, self.out_dir = Path(self.data_dir), Path(self.val_dir), Path(self.out_dir)
        self.init_checkpoint = Path(self.init_checkpoint)
        self.export_path = Path(self.export_path) if self.export_path else self.out_dir / "polaris_dagger.pt"
        if self.iterations < 1:
            raise ValueError(f"iterations must be >= 1, got {self.iterations}")
        if not 0.0 <= self.beta <= 1.0 or not 0.0 <= self.beta_decay <= 1.0:
            raise ValueError(f"beta and beta_decay must lie in [0, 1], got {self.beta}, {self.beta_decay}")
        if not 0.0 <= self.logged_share < 1.0:
            raise ValueError(f"logged_share must lie in [0, 1), got {self.logged_share}")
        if self.label_stride < 1 or self.workers < 0:
            raise ValueError(f"label_stride must be >= 1 and workers >= 0, got {self.label_stride}, {self.workers}")
        if self.export_path.resolve() == self.init_checkpoint.resolve():
            raise ValueError(f"--export {self.export_path} is the init checkpoint: it would be overwritten; export elsewhere")

    def beta_of(self, iteration: int) -> float:
        return self.beta * self.beta_decay ** (iteration - 1)

    def settings(self) -> Dict[str, Any]:
        """Everything that decides the results, JSON-ready."""
        out = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        out["augmentation"] = dataclasses.asdict(self.augmentation)
        return {k: str(v) if isinstance(v, Path) else v for k, v in out.items()}


# ------------------------------------------------------------------------------------------ files


def iteration_dir(out_dir: Path, iteration: int) -> Path:
    return out_dir / f"iter_{iteration:03d}"


def weights_after(config: DaggerConfig, iteration: int) -> Path:
    """The weights iteration `iteration` ends with (0: the init checkpoint)."""
    if iteration == 0:
        return config.init_checkpoint
    return iteration_dir(config.out_dir, iteration) / "train" / "polaris.pt"


# --------------------------------------------------------------------------------------- rollouts


def rollout_tasks(config: DaggerConfig, files: Sequence[Path], weights: Path, folder: Path, rollout: RolloutConfig,
                  seed: Tuple[int, ...], labelled: bool) -> List[RolloutTask]:
    return [RolloutTask(scenario=path, weights=weights, record=folder / "rollouts" / f"{path.name.split('.')[0]}.json",
                        rollout=rollout, seed=seed, samples_dir=folder / "samples" if labelled else None,
                        label_stride=config.label_stride, tag=folder.name)
            for path in files]


def summarize(records: Sequence[Dict[str, Any]]) -> Dict[str, Any]:
    """Mean closed-loop score and terms, how rollouts ended, steps driven by the expert."""
    ends: Dict[str, int] = {}
    for record in records:
        ends[record["end"]] = ends.get(record["end"], 0) + 1
    steps = sum(r["steps"] for r in records)
    return {
        "scenarios": len(records), "steps": steps, "ends": ends,
        "expert_step_share": sum(r["expert_steps"] for r in records) / max(steps, 1),
        "fallback_steps": sum(r["fallback_steps"] for r in records),
        "score": float(np.mean([r["score"]["score"] for r in records])),
        "terms": {k: float(np.mean([r["score"][k] for r in records])) for k in records[0]["score"]},
        "samples": sum(len(r["samples"]) for r in records),
    }


# ---------------------------------------------------------------------------------------- training


def logged_subset(files: Sequence[Path], new_samples: int, share: float, seed: int, features: FeatureConfig,
                  sampling: SamplingConfig = SamplingConfig()) -> List[Path]:
    """Logged scenario files, drawn without replacement, whose samples (as the trainer samples them)
    make up `share` of a mix with `new_samples` labelled ones (all of them when there are not enough)."""
    if share <= 0 or not files:
        return []
    wanted = math.ceil(share / (1.0 - share) * new_samples)
    order = np.random.default_rng(seed).permutation(len(files))
    chosen, samples = [], 0
    for index in order:
        if samples >= wanted:
            break
        samples += len(sampling.steps(load_scenario_file(files[index]).num_steps, features))
        chosen.append(files[index])
    return sorted(chosen)


def link_mix(folder: Path, files: Sequence[Path]) -> Path:
    """A fresh folder of symbolic links to `files` (the trainer reads a folder; the feature cache keys
    files by their resolved path, so linked files reuse their cached features)."""
    if folder.exists():
        shutil.rmtree(folder)
    folder.mkdir(parents=True)
    for path in files:
        link = folder / Path(path).name
        if link.exists():
            raise ValueError(f"two training files share the name {link.name}: {path}")
        link.symlink_to(Path(path).resolve())
    return folder


def train_iteration(config: DaggerConfig, iteration: int, weights: Path, samples: Sequence[Path],
                    logged: Sequence[Path]) -> Dict[str, Any]:
    """Train from `weights` on the labelled samples and logged files. Each iteration caches its own mix
    (in its training folder): the cache records a sample's scenario by the path it was first cached
    from, which another iteration's links would not match (caching runs at ~25 scenario files/s)."""
    folder = iteration_dir(config.out_dir, iteration)
    mix = link_mix(folder / "mix", [*samples, *logged])
    out = folder / "train"
    if out.exists():  # a training that did not finish: start it again from the same weights
        shutil.rmtree(out)
    run = TrainRunConfig(
        data_dir=mix, out_dir=out, init_weights=weights,
        epochs=config.epochs, warmup_epochs=config.warmup_epochs, batch_size=config.batch_size, lr=config.lr,
        max_steps=config.max_steps, val_fraction=config.val_fraction, split_seed=config.seed,
        seed=config.seed + iteration, augmentation=config.augmentation, progress=config.progress,
    )
    result = train(run)
    return {"exported": str(result.exported), "train_samples": result.num_train_samples,
            "val_samples": result.num_val_samples, "metrics": result.metrics, "wall_s": result.wall_seconds,
            "samples_per_s": result.throughput.samples_per_second}


# -------------------------------------------------------------------------------------- validation


def validate(config: DaggerConfig, iteration: int, val_files: Sequence[Path]) -> Dict[str, Any]:
    """Closed-loop score (beta 0) and open-loop minFDE1 of the weights iteration `iteration` ends with."""
    folder = iteration_dir(config.out_dir, iteration)
    done = read_json(folder / VALIDATION_FILE)
    if done is not None:
        return done
    weights = weights_after(config, iteration)
    started = time.perf_counter()
    rollout = RolloutConfig(max_steps=config.max_rollout_steps, ego_history_steps=config.ego_history_steps)
    tasks = rollout_tasks(config, val_files, weights, folder / "validation", rollout, (config.seed, iteration, 1), False)
    records = run_rollouts(tasks, config.workers, config.progress, f"validation {iteration}")
    closed = time.perf_counter()
    model, checkpoint = load_model(weights)
    open_loop = evaluate_files(val_files, checkpoint.feature_config, model, EvaluationConfig())
    result = {"iteration": iteration, "weights": str(weights), "closed_loop": summarize(records),
              "per_scenario": {r["token"]: r["score"]["score"] for r in records},
              "minFDE1": open_loop.metrics[POLARIS]["minFDE1"], "open_loop_frames": open_loop.num_frames,
              "closed_loop_s": closed - started, "open_loop_s": time.perf_counter() - closed}
    write_json(folder / VALIDATION_FILE, result)
    return result


def write_curve(out_dir: Path, validations: Sequence[Dict[str, Any]]) -> Path:
    """RUN/curve.json and RUN/curve.png: the validation score and minFDE1 per iteration."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    curve = [{"iteration": v["iteration"], "closed_loop_score": v["closed_loop"]["score"], "minFDE1": v["minFDE1"],
              "ends": v["closed_loop"]["ends"]} for v in validations]
    write_json(out_dir / CURVE_JSON, curve)
    x = [c["iteration"] for c in curve]
    figure, left = plt.subplots(figsize=(6, 3.6))
    left.plot(x, [c["closed_loop_score"] for c in curve], "o-", color="tab:blue")
    left.set_xlabel("iteration (0: the init checkpoint)")
    left.set_ylabel("closed-loop score (NR-CLS structure)", color="tab:blue")
    left.set_xticks(x)
    right = left.twinx()
    right.plot(x, [c["minFDE1"] for c in curve], "s--", color="tab:red")
    right.set_ylabel("open-loop minFDE1 (m)", color="tab:red")
    left.set_title(f"validation: {validations[0]['closed_loop']['scenarios']} held-out scenarios")
    figure.tight_layout()
    path = out_dir / CURVE_PNG
    temporary = path.with_name(f".{path.name}.tmp.png")
    figure.savefig(temporary, dpi=110)
    plt.close(figure)
    os.replace(temporary, path)
    return path


# ------------------------------------------------------------------------------------------ export


def scenario_seeds(files: Sequence[Path]) -> List[Optional[int]]:
    return [load_scenario_file(path).metadata.seed for path in files]


def export(config: DaggerConfig, iteration: int, lineage: Dict[str, Any]) -> Path:
    """The weights of `iteration` in float16, atomically over `config.export_path`, lineage recorded."""
    trained = load_checkpoint(weights_after(config, iteration))
    metadata = {**trained.metadata, "lineage": {**lineage, "iterations": iteration}}
    return save_checkpoint(config.export_path, trained.state_dict, trained.model_config, trained.feature_config,
                           metadata=metadata, half_precision=True)


# -------------------------------------------------------------------------------------------- loop


def check_settings(config: DaggerConfig) -> None:
    """A run folder holds one run: resuming with other settings would mix two runs' results."""
    path = config.out_dir / SETTINGS_FILE
    settings = {k: v for k, v in config.settings().items() if k not in RESUMABLE}
    settings["init_sha256"] = file_sha256(config.init_checkpoint)
    recorded = read_json(path)
    if recorded is None:
        write_json(path, settings)
        return
    differing = sorted(k for k in set(settings) | set(recorded) if settings.get(k) != recorded.get(k))
    if differing:
        raise ValueError(f"{config.out_dir} holds a run with other settings ({', '.join(differing)}); "
                         "resume with the same settings or use another --out")


def run(config: DaggerConfig) -> Dict[str, Any]:
    """Run (or resume) the loop; returns the curve and where the export and its plot are."""
    files, val_files = scenario_files(config.data_dir), scenario_files(config.val_dir)
    overlap = {f.resolve() for f in files} & {f.resolve() for f in val_files}
    if overlap:
        raise ValueError(f"{len(overlap)} validation scenario(s) are also training scenarios (e.g. {sorted(overlap)[0]})")
    config.out_dir.mkdir(parents=True, exist_ok=True)
    check_settings(config)
    lineage = {
        "method": "closed-loop data loop (polaris-planner dagger): rollouts labelled by the worlds' any-state expert",
        "init_checkpoint": str(config.init_checkpoint), "init_sha256": file_sha256(config.init_checkpoint),
        "init_lineage": load_checkpoint(config.init_checkpoint).metadata.get("lineage"),
        "settings": {k: v for k, v in config.settings().items() if k not in ("workers", "progress", "command")},
        "command": config.command,
        "data": {"dir": str(config.data_dir), "files": len(files), "scenario_seeds": scenario_seeds(files)},
        "validation": {"dir": str(config.val_dir), "files": len(val_files), "scenario_seeds": scenario_seeds(val_files)},
    }
    features = load_checkpoint(config.init_checkpoint).feature_config
    validations = [validate(config, 0, val_files)]
    write_curve(config.out_dir, validations)
    samples: List[Path] = []
    for iteration in range(1, config.iterations + 1):
        folder = iteration_dir(config.out_dir, iteration)
        manifest = read_json(folder / ITERATION_MANIFEST)
        if manifest is not None:  # finished before
            samples += [Path(p) for p in manifest["rollout"]["sample_files"]]
            validations.append(read_json(folder / VALIDATION_FILE))
            continue
        weights = weights_after(config, iteration - 1)
        times: Dict[str, float] = {}
        started = time.perf_counter()
        rollout_manifest = read_json(folder / ROLLOUT_MANIFEST)
        if rollout_manifest is None:
            rollout = RolloutConfig(max_steps=config.max_rollout_steps, expert_probability=config.beta_of(iteration),
                                    ego_history_steps=config.ego_history_steps)
            tasks = rollout_tasks(config, files, weights, folder, rollout, (config.seed, iteration, 0), True)
            records = run_rollouts(tasks, config.workers, config.progress, f"rollouts {iteration}")
            rollout_manifest = {"iteration": iteration, "beta": config.beta_of(iteration), "weights": str(weights),
                                "weights_sha256": file_sha256(weights), "summary": summarize(records),
                                "sample_files": [p for r in records for p in r["samples"]],
                                "drive_s": sum(r["drive_s"] for r in records), "label_s": sum(r["label_s"] for r in records),
                                "wall_s": time.perf_counter() - started}
            write_json(folder / ROLLOUT_MANIFEST, rollout_manifest)
        times["rollout_s"] = rollout_manifest["wall_s"]
        new = [Path(p) for p in rollout_manifest["sample_files"]]
        samples += new
        logged = logged_subset(files, len(samples), config.logged_share, config.seed + iteration, features)
        started = time.perf_counter()
        training = train_iteration(config, iteration, weights, samples, logged)
        times["train_s"] = time.perf_counter() - started
        started = time.perf_counter()
        validation = validate(config, iteration, val_files)
        validations.append(validation)
        curve = write_curve(config.out_dir, validations)
        times["validation_s"] = time.perf_counter() - started
        lineage["curve"] = [{"iteration": v["iteration"], "closed_loop_score": v["closed_loop"]["score"],
                             "minFDE1": v["minFDE1"]} for v in validations]
        exported = export(config, iteration, lineage)
        write_json(folder / ITERATION_MANIFEST, {
            "iteration": iteration, "beta": config.beta_of(iteration), "weights_in": str(weights),
            "weights_out": str(weights_after(config, iteration)),
            "weights_out_sha256": file_sha256(weights_after(config, iteration)),
            "rollout": rollout_manifest, "mix": {"labelled_samples": len(samples), "logged_files": [str(p) for p in logged]},
            "train": training, "validation": {k: validation[k] for k in ("closed_loop", "minFDE1")},
            "export": str(exported), "curve": str(curve), "times": times,
        })
    return {"curve": read_json(config.out_dir / CURVE_JSON), "export": str(config.export_path),
            "curve_png": str(config.out_dir / CURVE_PNG)}
