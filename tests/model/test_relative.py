"""The restructured relative-embedding layer equals a plain, literal implementation of the paper's."""

import pytest
import torch
import torch.nn.functional as F

from polaris_planner.model.map_encoder import PointNet
from polaris_planner.model import relative
from polaris_planner.model.relative import RelativeAttentionLayer, row_blocks
from tests.synthetic import single_thread


@pytest.fixture(autouse=True)
def _one_thread():
    with single_thread():
        yield


def literal_layer(layer: RelativeAttentionLayer, query, key, edge, key_valid):
    """The paper's layer written out: concatenate [edge, key, query] for every pair, project, build
    keys/values per pair with the attention's own projections, mask padded keys."""
    b, q_len, n, _ = edge.shape
    pairs = torch.cat([edge, key[:, None].expand(b, q_len, n, -1), query[:, :, None].expand(b, q_len, n, -1)], -1)
    memory = layer.proj_memory(pairs)
    new_edge = layer.norm_edge(edge + layer.proj_edge(memory)) if layer.update_edge else edge
    attended = layer.multihead_attn(
        query.reshape(b * q_len, 1, -1),
        memory.reshape(b * q_len, n, -1),
        memory.reshape(b * q_len, n, -1),
        key_padding_mask=(~key_valid)[:, None].expand(b, q_len, n).reshape(b * q_len, n),
        need_weights=False,
    )[0].view(b, q_len, -1)
    x = layer.norm2(query + attended)
    x = layer.norm3(x + layer.linear2(F.gelu(layer.linear1(x))))
    return x, new_edge


def blocked(layer, query, key, edge, key_valid):
    """Run the layer on row blocks of the edges (as RelativeTransformer does) and re-join them."""
    blocks = row_blocks(*edge.shape[:3])
    x, edges = layer(query, key, [edge[:, rows] for rows in blocks], blocks, key_valid)
    return x, torch.cat(edges, dim=1)


@pytest.fixture(params=[8, 10**6], ids=["many_blocks", "one_block"])
def block_pairs(request, monkeypatch):
    monkeypatch.setattr(relative, "ROW_BLOCK_PAIRS", request.param)
    return request.param


def test_folded_layer_equals_literal_layer(block_pairs):
    torch.manual_seed(0)
    for update_edge in (True, False):
        layer = RelativeAttentionLayer(32, 24, 4, 48, dropout=0.2, update_edge=update_edge).eval()
        with torch.no_grad():  # non-zero biases, so that folding them is exercised
            for p in layer.parameters():
                p.add_(0.1 * torch.randn_like(p))
        query, key = torch.randn(2, 5, 32), torch.randn(2, 7, 32)
        edge = torch.randn(2, 5, 7, 24)
        key_valid = torch.ones(2, 7, dtype=torch.bool)
        key_valid[1, 4:] = False
        got_x, got_edge = blocked(layer, query, key, edge, key_valid)
        assert len(row_blocks(*edge.shape[:3])) == (1 if block_pairs > 100 else 5)
        want_x, want_edge = literal_layer(layer, query, key, edge, key_valid)
        assert torch.allclose(got_x, want_x, atol=1e-5), (got_x - want_x).abs().max()
        assert torch.allclose(got_edge, want_edge, atol=1e-5)


def test_folded_layer_gradients_equal_literal_layer(block_pairs):
    torch.manual_seed(1)
    layer = RelativeAttentionLayer(16, 16, 2, 32, dropout=0.0, update_edge=True).double()
    query, key, edge = torch.randn(1, 3, 16).double(), torch.randn(1, 4, 16).double(), torch.randn(1, 3, 4, 16).double()
    valid = torch.tensor([[True, True, False, True]])
    grads = []
    for fn in (lambda *a: blocked(layer, *a), lambda *a: literal_layer(layer, *a)):
        layer.zero_grad()
        x, e = fn(query, key, edge, valid)
        (x.square().sum() + e.sum()).backward()
        grads.append([p.grad.clone() for p in layer.parameters()])
    for a, b in zip(*grads):
        assert torch.allclose(a, b, atol=1e-10)


def test_pointnet_split_equals_concatenation_and_ignores_invalid_points():
    torch.manual_seed(2)
    net = PointNet(4, 16, 24, 8).eval()
    points = torch.randn(3, 6, 4)
    valid = torch.ones(3, 6, dtype=torch.bool)
    valid[1, 3:] = False
    valid[2] = False
    got = net(points, valid)
    h = net.first(points)
    pooled = h.masked_fill(~valid[..., None], float("-inf")).amax(1)
    pooled = torch.where(valid.any(1, keepdim=True), pooled, 0.0)
    h2 = net.second(torch.cat([h, pooled[:, None].expand_as(h)], -1))
    want = h2.masked_fill(~valid[..., None], float("-inf")).amax(1)
    want = torch.where(valid.any(1, keepdim=True), want, 0.0)
    assert torch.allclose(got, want, atol=1e-6)
    assert torch.equal(got[2], torch.zeros(8))
    garbage = points.clone()
    garbage[1, 3:] = 1e3
    assert torch.allclose(net(garbage, valid), got, atol=1e-6)
