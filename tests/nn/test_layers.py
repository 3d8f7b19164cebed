import pytest
import torch

from layer_checks import check_batch_matches_alone, check_compile, check_gradients, check_reset_parameters
from torch_unisoma.nn import (AdaptiveAllocation, ContactModule, DeformationModule, EdgeAugmentedSlice,
                              EdgeInteraction, FFN, NormedMLP, SliceAttention, SliceDecoder, TokenAttention,
                              UnisomaProcessor)
from torch_unisoma.ops import knn_graph

SIZES = [12, 7, 9]   # points of three object instances (the graphs of a PyG batch)
C, M = 8, 4


def instances(channels=C, shuffle=False, seed=0):
    """x [N, channels], index [N], kNN edge_index [2, E] in the batch's numbering, edge_attr [E, 1]."""
    g = torch.Generator().manual_seed(seed)
    index = torch.repeat_interleave(torch.arange(len(SIZES)), torch.tensor(SIZES))
    pos = torch.randn(index.numel(), 3, generator=g)
    edge_index = knn_graph(pos, 3, batch=index)
    edge_attr = (pos[edge_index[0]] - pos[edge_index[1]]).norm(dim=-1, keepdim=True)
    x = torch.randn(index.numel(), channels, generator=g)
    if shuffle:   # points of the instances interleaved: edges follow their points
        perm = torch.randperm(index.numel(), generator=g)
        rank = torch.empty_like(perm)
        rank[perm] = torch.arange(perm.numel())
        x, index, edge_index = x[perm], index[perm], rank[edge_index]
    return x, index, edge_index, edge_attr


def alone(s, channels=C):
    """Instance ``s`` of :func:`instances` by itself, renumbered from 0."""
    x, index, edge_index, edge_attr = instances(channels)
    keep = index == s
    start = int(keep.nonzero()[0])
    edges = keep[edge_index[1]]
    return x[keep], torch.zeros(int(keep.sum()), dtype=torch.long), edge_index[:, edges] - start, edge_attr[edges]


def tokens(num=3, seed=0):
    g = torch.Generator().manual_seed(seed)
    return [torch.randn(len(SIZES), M, C, generator=g) for _ in range(num)]


def warm(layer):
    """Parameters away from their initial values, so a mix-up of weights would show."""
    g = torch.Generator().manual_seed(1)
    with torch.no_grad():
        for p in layer.parameters():
            p.add_(0.3 * torch.randn(p.shape, generator=g))
    return layer


# --- the point layers: x, index, edges -------------------------------------------------
@pytest.mark.parametrize("use_edges", [False, True], ids=["points", "edges"])
@pytest.mark.parametrize("fast", [True, False], ids=["fast", "readable"])
def test_slice_is_a_pyg_layer(use_edges, fast):
    torch.manual_seed(0)
    layer = warm(EdgeAugmentedSlice(C, M, use_edges=use_edges, fast=fast))
    x, index, edge_index, edge_attr = instances()
    edges = (edge_index, edge_attr) if use_edges else ()
    z, w = layer(x, index, *edges)
    assert z.shape == (len(SIZES), M, C) and w.shape == (x.size(0), M)
    assert repr(layer) == (f"EdgeAugmentedSlice({C}, num_slices={M}"
                           f"{', use_edges=True, edge_channels=1' if use_edges else ''}, fast={fast})")
    check_gradients(layer, (x, index, *edges))
    check_batch_matches_alone(lambda _: list(layer(x, index, *edges)),
                              lambda s: list(layer(*alone(s)[:2], *(alone(s)[2:] if use_edges else ()))),
                              len(SIZES), lambda out, s: [out[0][s:s + 1], out[1][index == s]])
    check_compile(layer, (x, index, *edges))
    check_reset_parameters(layer)


def test_slice_takes_interleaved_instances_and_ptr():
    torch.manual_seed(0)
    layer = warm(EdgeAugmentedSlice(C, M, use_edges=True))
    z, w = layer(*instances())
    x, index, edge_index, edge_attr = instances(shuffle=True)
    z_shuffled, w_shuffled = layer(x, index, edge_index, edge_attr)
    torch.testing.assert_close(z_shuffled, z)
    x0, index0, e0, a0 = instances()
    ptr = torch.tensor([0] + SIZES).cumsum(0)
    torch.testing.assert_close(layer(x0, index0, e0, a0, ptr=ptr)[0], z)


def test_slice_weights_are_a_distribution_at_both_temperature_clamps():
    m = EdgeAugmentedSlice(8, 4)
    x = 50 * torch.randn(30, 8)
    for t in (1e-6, 1e6):
        with torch.no_grad():
            m.temperature.fill_(t)
        z, w = m(x)
        assert torch.isfinite(z).all()
        torch.testing.assert_close(w.sum(-1), torch.ones(30))


@pytest.mark.parametrize("bad, match", [
    (dict(x=torch.randn(5, 3)), r"x of shape \[N, 8\]"),
    (dict(index=torch.zeros(4, dtype=torch.long)), r"index of shape \[5\]"),
    (dict(edge_attr=torch.randn(2, 2)), r"edge_attr of shape \[2, 1\]"),
    (dict(edge_index=None), "edge_index .* required"),
])
def test_slice_names_a_bad_input(bad, match):
    inputs = dict(x=torch.randn(5, 8), index=torch.zeros(5, dtype=torch.long),
                  edge_index=torch.tensor([[0, 1], [1, 2]]), edge_attr=torch.rand(2, 1))
    inputs.update(bad)
    with pytest.raises(ValueError, match=match):
        EdgeAugmentedSlice(8, 4, use_edges=True)(**inputs)


@pytest.mark.parametrize("bad, match", [
    (dict(index=torch.zeros(5)), r"integer instance ids \(torch.long\), got torch.float32"),
    (dict(index=torch.full((5,), -1)), "non-negative instance ids, got -1"),
])
def test_slice_names_a_bad_index(bad, match):
    inputs = dict(x=torch.randn(5, 8), index=torch.zeros(5, dtype=torch.long))
    inputs.update(bad)
    with pytest.raises(ValueError, match=match):
        EdgeAugmentedSlice(8, 4)(**inputs)


@pytest.mark.parametrize("x, match", [
    (torch.randn(5, 3), r"expected x of shape \[N, 6\], got \[5, 3\]"),
    (torch.randn(5), r"expected x of shape \[N, 6\], got \[5\]"),
    (torch.randn(5, 6, dtype=torch.float64), r"x is torch.float64, the layer's weights are torch.float32"),
])
def test_slice_attention_names_a_bad_x_before_any_matmul(x, match):
    with pytest.raises(ValueError, match=match):
        SliceAttention(6, 5, hidden_channels=C, num_slices=M, heads=2)(x, torch.zeros(5, dtype=torch.long))


@pytest.mark.parametrize("use_edges", [False, True], ids=["points", "edges"])
def test_an_empty_batch_gives_an_empty_output_and_gradient(use_edges):
    layer = SliceAttention(6, 5, hidden_channels=C, num_slices=M, heads=2, use_edges=use_edges)
    x = torch.randn(0, 6, requires_grad=True)
    edges = (torch.zeros(2, 0, dtype=torch.long), torch.zeros(0, 1)) if use_edges else ()
    for index in (torch.zeros(0, dtype=torch.long), None):
        out = layer(x, index, *edges)
        assert out.shape == (0, 5)
        out.sum().backward()
        assert x.grad.shape == (0, 6)


def test_slice_without_edge_branch_refuses_edges():
    with pytest.raises(ValueError, match="use_edges=False"):
        EdgeAugmentedSlice(8, 4)(torch.randn(3, 8), None, torch.tensor([[0], [1]]), torch.rand(1, 1))


@pytest.mark.parametrize("fast", [True, False], ids=["fast", "readable"])
def test_decoder_is_a_pyg_layer(fast):
    torch.manual_seed(0)
    layer = warm(SliceDecoder(C, 5, mlp_ratio=2, fast=fast))
    x, index, _, _ = instances()
    z, w = tokens(1)[0], torch.rand(x.size(0), M).softmax(-1)
    out = layer(z, w, x, index)
    assert out.shape == (x.size(0), 5) and repr(layer) == f"SliceDecoder({C}, 5, fast={fast})"
    check_gradients(layer, (z, w, x, index))
    check_batch_matches_alone(lambda _: [layer(z, w, x, index)],
                              lambda s: [layer(z[s:s + 1], w[index == s], x[index == s])],
                              len(SIZES), lambda out, s: [out[0][index == s]])
    check_compile(layer, (z, w, x, index))
    check_reset_parameters(layer)


@pytest.mark.parametrize("use_edges", [False, True], ids=["points", "edges"])
def test_slice_attention_is_a_pyg_layer(use_edges):
    torch.manual_seed(0)
    # eval(): a BatchNorm shares its statistics across the graphs of a batch in training
    layer = warm(SliceAttention(6, 5, hidden_channels=C, num_slices=M, heads=2, mlp_ratio=2,
                                use_edges=use_edges)).eval()
    x, index, edge_index, edge_attr = instances(6)
    edges = (edge_index, edge_attr) if use_edges else ()
    out = layer(x, index, *edges)
    assert out.shape == (x.size(0), 5)
    assert repr(layer) == (f"SliceAttention(6, 5, hidden_channels={C}, num_slices={M}, heads=2, use_edges={use_edges}, "
                           f"residual=False, norm='batch_norm', init='scaled', attention_gain=0.1)")
    check_gradients(layer, (x, index, *edges))
    check_batch_matches_alone(lambda _: [layer(x, index, *edges)],
                              lambda s: [layer(*alone(s, 6)[:2], *(alone(s, 6)[2:] if use_edges else ()))],
                              len(SIZES), lambda out, s: [out[0][index == s]])
    check_compile(layer, (x, index, *edges))
    check_reset_parameters(layer)


# --- the token layers: [S, M, C] ----------------------------------------------------
def token_layer_cases():
    return [
        ("TokenAttention", lambda: TokenAttention(C, heads=2), lambda t: (t[0],), f"TokenAttention({C}, heads=2)"),
        ("ContactModule", lambda: ContactModule(C, heads=2), lambda t: (t[0], t[1]), f"ContactModule({C}, heads=2)"),
        ("AdaptiveAllocation", lambda: AdaptiveAllocation(C, mlp_ratio=2, refine=True), lambda t: (t,),
         f"AdaptiveAllocation({C}, refine=True)"),
        ("DeformationModule", lambda: DeformationModule(C, heads=2, mlp_ratio=2, num_loads=2, num_contacts=2),
         lambda t: ([t[0], t[1]], [t[1], t[2]], t[2]), f"DeformationModule({C}, heads=2, num_loads=2, num_contacts=2)"),
        ("UnisomaProcessor", lambda: UnisomaProcessor(C, 2, [(0, 1), (0, 2), (1, 2)], 1, heads=2, mlp_ratio=2),
         lambda t: ([t[0], t[1]], [t[2]], [t[1]]), "UnisomaProcessor(contacts=[(0, 1), (0, 2), (1, 2)], "
                                                   "num_deformable=2, fast=True)"),
        ("FFN", lambda: FFN(C, 16, 5), lambda t: (t[0],), f"FFN({C}, 16, 5, fast=True)"),
    ]


def select(args, s):
    """Instance ``s`` of every token tensor in ``args`` (nested in lists)."""
    if torch.is_tensor(args):
        return args[s:s + 1]
    return type(args)(select(a, s) for a in args)


@pytest.mark.parametrize("name, make, args_of, expected_repr", token_layer_cases(),
                         ids=[c[0] for c in token_layer_cases()])
def test_token_layer_is_a_pyg_layer(name, make, args_of, expected_repr):
    torch.manual_seed(0)
    layer = warm(make())
    args = args_of(tokens())
    out = layer(*args)
    first = out[0] if isinstance(out, list) else out
    assert first.shape[0] == len(SIZES) and first.shape[1:] in ((M, C), (M, 5))
    assert repr(layer) == expected_repr
    check_gradients(layer, args)
    as_list = lambda result: result if isinstance(result, list) else [result]
    check_batch_matches_alone(lambda _: as_list(layer(*args)), lambda s: as_list(layer(*select(args, s))),
                              len(SIZES), lambda out, s: [o[s:s + 1] for o in out])
    check_compile(layer, args)
    check_reset_parameters(layer)


def test_attention_uses_the_full_width_scale():
    torch.manual_seed(0)
    m = TokenAttention(8, heads=2)
    z = torch.randn(3, 5, 8)
    q, k, v = m.lin_q(m.norm_q(z)), m.lin_k(m.norm_k(z)), m.lin_v(m.norm_v(z))
    heads = [(q[..., h * 4:(h + 1) * 4] @ k[..., h * 4:(h + 1) * 4].transpose(1, 2) / 8 ** 0.5).softmax(-1)
             @ v[..., h * 4:(h + 1) * 4] for h in range(2)]
    torch.testing.assert_close(m(z), z + m.lin_out(torch.cat(heads, -1)), atol=1e-6, rtol=1e-5)


def test_allocation_of_identical_interactions_returns_that_interaction():
    m = AdaptiveAllocation(8, refine=False)
    s = torch.randn(2, 4, 8)
    torch.testing.assert_close(m([s, s, s]), s)


def test_attention_rejects_heads_that_do_not_divide_width():
    with pytest.raises(ValueError, match="divide"):
        TokenAttention(10, heads=3)


@pytest.mark.parametrize("make, argument", [
    (lambda bad: EdgeAugmentedSlice(8, bad), "num_slices"),
    (lambda bad: EdgeAugmentedSlice(bad, 4), "hidden_channels"),
    (lambda bad: TokenAttention(8, heads=bad), "heads"),
    (lambda bad: SliceDecoder(8, 3, mlp_ratio=bad), "mlp_ratio"),
    (lambda bad: SliceAttention(4, bad), "out_channels"),
    (lambda bad: SliceAttention(4, 4, num_slices=bad), "num_slices"),
])
@pytest.mark.parametrize("bad", [0, -2, 2.0])
def test_a_size_that_is_not_a_positive_integer_is_named_at_construction(make, argument, bad):
    with pytest.raises(ValueError, match=rf"{argument} must be a positive integer, got {bad!r}"):
        make(bad)


# --- the graph baselines' layers ----------------------------------------------------
def test_baseline_layers_are_pyg_layers():
    torch.manual_seed(0)
    x, index, edge_index, _ = instances()
    mlp = NormedMLP(C, 16, 5)
    assert mlp(x).shape == (x.size(0), 5)
    check_gradients(mlp, (x,))
    check_reset_parameters(mlp)
    layer = EdgeInteraction(C)
    edge_attr = torch.randn(edge_index.size(1), C)
    m, e = layer(x, edge_index, edge_attr)
    assert m.shape == x.shape and e.shape == edge_attr.shape and repr(layer) == f"EdgeInteraction({C})"
    check_gradients(layer, (x, edge_index, edge_attr))
    check_reset_parameters(layer)
