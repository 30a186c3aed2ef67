"""The network's input contract: field shapes and dtypes, padding, collation and its refusals."""

import numpy as np
import pytest
import torch

from polaris_planner.contract import (
    FIELDS,
    AgentType,
    ContractError,
    MapElementType,
    TrafficLightState,
    collate,
    empty_sample,
    sample_from_dict,
)


def _sample(agents: int, elements: int, history: int = 3, future: int = 4, points: int = 5, seed: int = 0):
    """A sample of random values whose every field differs from its padding value."""
    rng = np.random.default_rng(seed)
    sample = empty_sample(agents, elements, history, future, points)
    for name, spec in FIELDS.items():
        array = getattr(sample, name)
        if spec.dtype == np.bool_:
            array[:] = True
        elif spec.dtype == np.int64:
            array[:] = int(spec.pad) + 1
        else:
            array[:] = rng.uniform(1.0, 2.0, size=array.shape)
    return sample


def test_empty_sample_holds_the_padding_values_in_the_contracts_shapes():
    sample = empty_sample(3, 2, 21, 80, 20)
    assert sample.dims() == {"A": 3, "T": 21, "F": 80, "M": 2, "P": 20}
    assert sample.agent_history_xy.shape == (3, 21, 2) and sample.map_points_xy.shape == (2, 20, 2)
    assert (sample.agent_type == int(AgentType.OTHER)).all() and (sample.map_type == int(MapElementType.LANE)).all()
    assert (sample.map_traffic_light == int(TrafficLightState.UNKNOWN)).all()
    assert not sample.agent_valid.any() and not sample.map_valid.any()
    for name, spec in FIELDS.items():
        assert getattr(sample, name).dtype == spec.dtype, name


def test_collate_pads_agents_and_map_elements_with_their_padding_values():
    small, large = _sample(2, 1, seed=1), _sample(4, 3, seed=2)
    batch = collate([small, large])
    assert batch.batch_size == 2 and batch.dims() == {"B": 2, "A": 4, "T": 3, "F": 4, "M": 3, "P": 5}
    np.testing.assert_array_equal(batch.agent_history_xy[0, :2].numpy(), small.agent_history_xy)
    np.testing.assert_array_equal(batch.agent_history_xy[1].numpy(), large.agent_history_xy)
    assert not batch.agent_valid[0, 2:].any() and batch.agent_valid[0, :2].all()
    assert (batch.agent_type[0, 2:] == int(AgentType.OTHER)).all()
    assert (batch.map_traffic_light[0, 1:] == int(TrafficLightState.UNKNOWN)).all()
    assert float(batch.map_points_xy[0, 1:].abs().sum()) == 0.0
    picked = batch.select([1])
    assert picked.batch_size == 1 and torch.equal(picked.target_xy[0], batch.target_xy[1])


def test_collate_refuses_disagreeing_fixed_dimensions_and_empty_lists():
    with pytest.raises(ContractError, match="dimension T"):
        collate([_sample(2, 1, history=3), _sample(2, 1, history=4)])
    with pytest.raises(ContractError, match="empty"):
        collate([])


def test_validation_names_the_field():
    arrays = _sample(2, 1).as_dict()
    with pytest.raises(ContractError, match="unknown fields: bogus"):
        sample_from_dict({**arrays, "bogus": np.zeros(1)})
    with pytest.raises(ContractError, match="missing fields: agent_scored"):
        sample_from_dict({k: v for k, v in arrays.items() if k != "agent_scored"})
    with pytest.raises(ContractError, match="agent_size: expected dtype float32"):
        sample_from_dict({**arrays, "agent_size": arrays["agent_size"].astype(np.float64)})
    with pytest.raises(ContractError, match="agent_size: dimension must be 2"):
        sample_from_dict({**arrays, "agent_size": np.zeros((2, 3), np.float32)})
    with pytest.raises(ContractError, match="target_xy: dimension A is 3, elsewhere 2"):
        sample_from_dict({**arrays, "target_xy": np.zeros((3, 4, 2), np.float32)})
    with pytest.raises(ContractError, match="map_valid: expected dims"):
        sample_from_dict({**arrays, "map_valid": np.zeros((1, 1), bool)})
    with pytest.raises(ContractError, match="A >= 1"):
        empty_sample(0, 1, 3, 4, 5).dims()
    restored = sample_from_dict(arrays)
    assert all(np.array_equal(getattr(restored, k), v) for k, v in arrays.items())
