"""Fixtures for the Argoverse 2 tests: the real scenario in shared/ and small synthetic scenarios."""

from __future__ import annotations

from pathlib import Path

import pytest

from polaris_planner.av2.reader import Av2Scenario, read_scenario

from tests.synthetic import write_av2_scenario

# The repository's parent holds shared/ (the steering checkout lays it beside the project).
REAL_SCENARIO_DIR = (
    Path(__file__).resolve().parents[2].parent
    / "shared" / "data" / "av2_forecasting" / "0a1e6f0a-1817-4a98-b02e-db8c9327d151"
)


@pytest.fixture(scope="session")
def real_scenario_dir() -> Path:
    if not REAL_SCENARIO_DIR.is_dir():
        pytest.skip(f"real AV2 scenario not found at {REAL_SCENARIO_DIR} (shared/ is not beside the repo)")
    return REAL_SCENARIO_DIR


@pytest.fixture(scope="session")
def real_scenario(real_scenario_dir: Path) -> Av2Scenario:
    return read_scenario(real_scenario_dir)


@pytest.fixture
def synthetic_dir(tmp_path: Path) -> Path:
    return write_av2_scenario(tmp_path)


def tiny_model_config(**overrides):
    """A small AV2 network: every component present, seconds to run on CPU."""
    from polaris_planner.model.config import PolarisConfig

    small = dict(hidden_dim=16, num_heads=2, relative_ff_dim=32, decoder_ff_dim=32, head_hidden_dim=32,
                 score_hidden_dim=16, agent_mlp_dim=16, lane_point_dim=16, lane_pool_dim=32, mamba_layers=1,
                 encoder_layers=1, refinement_stages=1, refinement_layers=1, refinement_self_blocks=1,
                 decoder_cross_blocks=1, decoder_self_blocks=1)
    return PolarisConfig.argoverse2(**{**small, **overrides})
