import pytest
import torch

from torch_unisoma.nn import (AdaptiveAllocation, ContactModule, EdgeAugmentedSlice, FFN, ObjectPartition,
                              SliceDecoder, TokenAttention, UnisomaProcessor, pad_runs, segment_matmul,
                              segment_sum, segment_transpose_matmul)

from torch_unisoma.nn import mlp
from torch_unisoma.nn import processor as processor_module
from torch_unisoma.nn import slice as slice_module

g = torch.Generator().manual_seed(0)


@pytest.mark.parametrize("sizes", [[17], [9, 9, 9], [5, 0, 12, 3], [0, 0]], ids=["one", "equal", "unequal", "empty"])
def test_segment_products_equal_the_per_scene_products(sizes):
    w, x = torch.rand(sum(sizes), 4, generator=g), torch.randn(sum(sizes), 6, generator=g)
    tokens = torch.randn(len(sizes), 4, 6, generator=g)
    expected_t = torch.stack([a.t() @ b for a, b in zip(w.split(sizes), x.split(sizes))])
    torch.testing.assert_close(segment_transpose_matmul(w, x, sizes), expected_t)
    expected = torch.cat([a @ t for a, t in zip(w.split(sizes), tokens)])
    torch.testing.assert_close(segment_matmul(w, tokens, sizes), expected)
    torch.testing.assert_close(segment_sum(x, sizes), torch.stack([b.sum(0) for b in x.split(sizes)]))


def test_partition_splits_by_object_then_scene_and_merges_back():
    object_id = torch.tensor([1, 0, 1, 0, 0, 1, 1])
    batch = torch.tensor([0, 0, 0, 1, 1, 1, 1])
    part = ObjectPartition(object_id, batch, num_objects=2, num_scenes=2)
    assert part.sizes == [[1, 2], [2, 2]]
    values = torch.arange(7.0)[:, None]
    parts = part.split(values)
    assert parts[0].view(-1).tolist() == [1, 3, 4] and parts[1].view(-1).tolist() == [0, 2, 5, 6]
    torch.testing.assert_close(part.merge(parts), values)
    assert part.local_index().tolist() == [0, 0, 1, 1, 2, 2, 3]


def naive_slice(m: EdgeAugmentedSlice, x, edge_index=None, edge_attr=None):
    """The authors' formulation for one scene, with the N x M x C intermediate."""
    fx = m.lin_fx(x)
    w = (m.lin_slice(m.lin_x(x) + m.placeholder) / m.temperature.clamp(0.01, 5)).softmax(-1)
    num = torch.einsum("nm,nc->mc", w, fx)
    den = w.sum(0)[:, None]
    if edge_index is not None:
        fe = m.lin_edge(edge_attr) + m.placeholder_edge
        we = m.lin_edge_slice((w[edge_index[0]] + w[edge_index[1]]) / m.temperature_edge.clamp(0.01, 5)).softmax(-1)
        gamma = x.size(0) / edge_index.size(1)
        num = num + gamma * torch.einsum("em,ec->mc", we, fe)
        den = den + gamma * we.sum(0)[:, None]
    return num / (den + 1e-5), w


@pytest.mark.parametrize("use_edges", [False, True])
def test_slice_equals_the_direct_formula(use_edges):
    torch.manual_seed(0)
    m = EdgeAugmentedSlice(8, 5, use_edges=use_edges)
    with torch.no_grad():
        m.temperature.uniform_(0.2, 2)
        if use_edges:
            m.lin_edge.weight.normal_()
    sizes = [12, 7]
    x = torch.randn(sum(sizes), 8, generator=g)
    edges = [torch.randint(0, n, (2, 3 * n), generator=g) for n in sizes]
    lengths = [torch.rand(3 * n, 1, generator=g) for n in sizes]
    kwargs = {}
    if use_edges:
        # indices local to the object: the second scene's points follow the first's
        kwargs = dict(edge_index=torch.cat([edges[0], edges[1] + sizes[0]], 1), edge_attr=torch.cat(lengths),
                      edge_sizes=[3 * n for n in sizes])
    tokens, w = m(x, sizes, **kwargs)
    for b, (xb, start) in enumerate(zip(x.split(sizes), (0, sizes[0]))):
        expected, wb = naive_slice(m, xb, edges[b] if use_edges else None, lengths[b] if use_edges else None)
        torch.testing.assert_close(tokens[b], expected, atol=1e-6, rtol=1e-5)
        torch.testing.assert_close(w[start:start + sizes[b]], wb)


@pytest.mark.parametrize("sizes", [[[13]], [[6, 6], [6, 6]], [[9, 4, 0], [2, 5, 3], [0, 0, 7]], [[0, 0]] * 3],
                         ids=["one object, one scene", "equal runs", "unequal and empty runs", "no points at all"])
@pytest.mark.parametrize("stack_from", [1, 100], ids=["stacked", "object by object"])
def test_stacked_slice_of_linear_encoders_equals_each_object_sliced_alone(sizes, stack_from, monkeypatch):
    monkeypatch.setattr(slice_module, "STACK_MIN_OBJECTS", stack_from)
    torch.manual_seed(0)
    slices = [EdgeAugmentedSlice(8, 5).double() for _ in sizes]
    encoders = [torch.nn.Linear(3, 8).double() for _ in sizes]
    with torch.no_grad():
        for m in slices:
            m.temperature.uniform_(0.2, 2)
    u = torch.randn(sum(map(sum, sizes)), 3, dtype=torch.float64, requires_grad=True)
    parts = u.split([sum(s) for s in sizes])
    tokens = EdgeAugmentedSlice.stacked_linear(slices, encoders, parts, sizes)
    assert tokens.shape == (len(sizes), len(sizes[0]), 5, 8)
    expected = torch.stack([m(e(x), s)[0] for m, e, x, s in zip(slices, encoders, parts, sizes)])
    torch.testing.assert_close(tokens, expected)
    params = [u] + [p for m in slices + encoders for p in m.parameters()]
    grad = torch.randn_like(tokens)
    for a, b in zip(torch.autograd.grad(tokens, params, grad, allow_unused=True),
                    torch.autograd.grad(expected, params, grad, allow_unused=True)):
        assert (a is None) == (b is None)
        if a is not None:
            torch.testing.assert_close(a, b)


def test_pad_runs_lays_runs_out_equally_and_masks_the_padding():
    x = torch.arange(10.0).view(5, 2)
    padded, mask = pad_runs(x, [3, 0, 2])
    assert padded.shape == (3, 3, 2) and mask.shape == (3, 3, 1)
    torch.testing.assert_close(padded[0], x[:3])
    assert padded[1].abs().sum() == 0 and mask[1].sum() == 0
    torch.testing.assert_close(padded[2, :2], x[3:])
    assert mask.view(-1).tolist() == [1, 1, 1, 0, 0, 0, 1, 1, 0]
    view, none = pad_runs(x[:4], [2, 2])
    assert none is None and view.data_ptr() == x.data_ptr()


def test_slice_weights_are_a_distribution_at_both_temperature_clamps():
    m = EdgeAugmentedSlice(8, 4)
    x = 50 * torch.randn(30, 8, generator=g)
    for t in (1e-6, 1e6):
        with torch.no_grad():
            m.temperature.fill_(t)
        tokens, w = m(x, [30])
        assert torch.isfinite(tokens).all()
        torch.testing.assert_close(w.sum(-1), torch.ones(30))


def test_attention_uses_the_full_width_scale():
    torch.manual_seed(0)
    m = TokenAttention(8, heads=2)
    z = torch.randn(3, 5, 8, generator=g)
    q, k, v = m.lin_q(m.norm_q(z)), m.lin_k(m.norm_k(z)), m.lin_v(m.norm_v(z))
    heads = [(q[..., h * 4:(h + 1) * 4] @ k[..., h * 4:(h + 1) * 4].transpose(1, 2) / 8 ** 0.5).softmax(-1)
             @ v[..., h * 4:(h + 1) * 4] for h in range(2)]
    torch.testing.assert_close(m(z), z + m.lin_out(torch.cat(heads, -1)), atol=1e-6, rtol=1e-5)


def test_allocation_of_identical_interactions_returns_that_interaction():
    m = AdaptiveAllocation(8, refine=False)
    s = torch.randn(2, 4, 8, generator=g)
    torch.testing.assert_close(m([s, s, s]), s)


def test_decoder_and_ffn_shapes_and_repr():
    dec = SliceDecoder(8, 5, mlp_ratio=2)
    out = dec(torch.randn(2, 4, 8), torch.rand(10, 4).softmax(-1), torch.randn(10, 8), [6, 4])
    assert out.shape == (10, 5)
    assert repr(FFN(3, 6, 8)) == "FFN(3, 6, 8)"
    assert "num_slices=4" in repr(EdgeAugmentedSlice(8, 4))


def test_attention_rejects_heads_that_do_not_divide_width():
    with pytest.raises(ValueError, match="divide"):
        TokenAttention(10, heads=3)


@pytest.mark.parametrize("block", [None, 3 * 11], ids=["one block", "blocks of 3 rows"])
@pytest.mark.parametrize("shape", [(7, 5), (2, 3, 5)])
def test_ffn_memory_saving_backward_equals_autograd(shape, block, monkeypatch):
    monkeypatch.setattr(mlp, "SMALL_ELEMENTS", 0)   # these few rows would take the plain path
    if block is not None:
        monkeypatch.setattr(mlp, "BLOCK_ELEMENTS", block)   # 3 rows of the 11-wide hidden layer
    torch.manual_seed(0)
    ffn = FFN(5, 11, 4).double()
    x = torch.randn(*shape, dtype=torch.float64, requires_grad=True)
    out = ffn(x)                                   # custom backward (grad enabled, no autocast)
    assert type(out.grad_fn).__name__.startswith("_LinearGeluLinear")
    plain = ffn.lin2(torch.nn.functional.gelu(ffn.lin1(x)))
    torch.testing.assert_close(out, plain)
    grad = torch.randn_like(out)
    got = torch.autograd.grad(out, [x] + list(ffn.parameters()), grad)
    expected = torch.autograd.grad(plain, [x] + list(ffn.parameters()), grad)
    for a, b in zip(got, expected):
        torch.testing.assert_close(a, b)


def test_ffn_blocks_are_smaller_on_cpu_than_on_an_accelerator():
    width = 512
    cpu = mlp._row_blocks(100_000, width, "cpu")
    gpu = mlp._row_blocks(100_000, width, "cuda")
    for blocks in (cpu, gpu):   # the blocks tile the rows, in order
        assert blocks[0].start == 0 and blocks[-1].stop == 100_000
        assert all(a.stop == b.start for a, b in zip(blocks, blocks[1:]))
    assert cpu[0].stop == mlp.BLOCK_ELEMENTS // width
    assert gpu[0].stop == mlp.ACCELERATOR_BLOCK_ELEMENTS // width > cpu[0].stop


def test_ffn_under_autocast_takes_the_plain_path():
    ffn = FFN(8, 16, 8)
    x = torch.randn(4, 8, requires_grad=True)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = ffn(x)
    assert out.dtype == torch.bfloat16
    out.float().sum().backward()
    assert ffn.lin1.weight.grad is not None and ffn.lin1.weight.grad.dtype == torch.float32


def test_ffn_under_cpu_autocast_pads_rows_to_a_bucket_without_changing_them():
    torch.manual_seed(0)
    ffn = FFN(8, 16, 4)
    x = torch.randn(mlp.AUTOCAST_ROW_BUCKET + 5, 8, requires_grad=True)
    seen = []
    ffn.lin1.register_forward_hook(lambda m, args, out: seen.append(args[0].size(0)))
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = ffn(x)
        plain = ffn.lin2(torch.nn.functional.gelu(ffn.lin1(x)))
    assert seen[0] == 2 * mlp.AUTOCAST_ROW_BUCKET and out.shape == (x.size(0), 4)
    torch.testing.assert_close(out, plain)
    grad, = torch.autograd.grad(out.float().sum(), x)
    expected, = torch.autograd.grad(plain.float().sum(), x)
    torch.testing.assert_close(grad, expected)


def test_slice_and_decoder_compute_in_float32_under_autocast():
    torch.manual_seed(0)
    m, decoder = EdgeAugmentedSlice(8, 4), SliceDecoder(8, 3, mlp_ratio=2)
    x = torch.randn(10, 8)
    tokens, w = m(x, [10])
    with torch.autocast("cpu", dtype=torch.bfloat16):
        tokens_ac, w_ac = m(x.bfloat16(), [10])
        out = decoder(tokens_ac, w_ac, x.bfloat16(), [10])
    assert tokens_ac.dtype == w_ac.dtype == torch.float32
    torch.testing.assert_close(w_ac, m(x.bfloat16().float(), [10])[1])
    assert out.dtype == torch.bfloat16                 # the FFNs still run in autocast's dtype


def test_ffn_takes_the_plain_path_on_a_few_rows_and_the_blocked_one_on_many():
    ffn = FFN(8, 64, 8)
    few = ffn(torch.randn(mlp.SMALL_ELEMENTS // 64, 8, requires_grad=True))
    many = ffn(torch.randn(mlp.SMALL_ELEMENTS // 64 + 1, 8, requires_grad=True))
    assert not type(few.grad_fn).__name__.startswith("_LinearGeluLinear")
    assert type(many.grad_fn).__name__.startswith("_LinearGeluLinear")


def test_stacked_contacts_equal_each_contact_module_alone():
    torch.manual_seed(0)
    contacts = [ContactModule(16, heads=4) for _ in range(3)]
    for c in contacts:   # LayerNorm affine away from (1, 0), so a mix-up of modules shows
        for norm in (c.norm_a, c.norm_b, c.attn.norm_q, c.attn.norm_k, c.attn.norm_v):
            torch.nn.init.normal_(norm.weight, 1.0, 0.3)
            torch.nn.init.normal_(norm.bias, 0.0, 0.3)
    g_a = torch.randn(3, 2, 5, 16, requires_grad=True)
    g_b = torch.randn(3, 2, 5, 16, requires_grad=True)
    out = ContactModule.stacked(contacts, g_a, g_b)
    expected = torch.stack([c(a, b) for c, a, b in zip(contacts, g_a, g_b)])
    torch.testing.assert_close(out, expected)
    params = [g_a, g_b] + [p for c in contacts for p in c.parameters()]
    grad = torch.randn_like(out)
    for a, b in zip(torch.autograd.grad(out, params, grad), torch.autograd.grad(expected, params, grad)):
        torch.testing.assert_close(a, b)


def test_processor_with_stacked_contacts_equals_one_by_one(monkeypatch):
    torch.manual_seed(0)
    processor = UnisomaProcessor(16, num_deformable=2, contact_pairs=[(0, 1), (0, 2), (1, 2)], num_loads=2, heads=4)
    tokens = lambda n: [torch.randn(2, 5, 16) for _ in range(n)]
    deformable, rigid, loads = tokens(2), tokens(1), tokens(2)
    stacked = processor(deformable, rigid, loads)
    monkeypatch.setattr(processor_module, "STACK_MIN_CONTACTS", 100)
    one_by_one = processor(deformable, rigid, loads)
    for a, b in zip(stacked, one_by_one):
        torch.testing.assert_close(a, b)
