r"""The fast form (torch_unisoma.nn.fast) computes what the readable form computes,
forward and backward."""
import copy
import threading

import pytest
import torch
from torch_geometric.data import Batch

from helpers import IN_CHANNELS, STAMP, scene
from torch_unisoma import SceneSchema, Unisoma
from torch_unisoma.nn import ContactModule, EdgeAugmentedSlice, FFN, FastPath, UnisomaProcessor
from torch_unisoma.nn import mlp
from torch_unisoma.nn.mlp import _row_blocks
from torch_unisoma.nn.segment import Segments


def assert_same_function(fast_fn, readable_fn, inputs, params, readable_params=None):
    """Equal outputs, and equal gradients of a random cotangent on ``inputs`` and on the
    parameters (``params`` of the fast form, ``readable_params`` of the readable one:
    the same by default)."""
    out_fast, out_readable = fast_fn(), readable_fn()
    out_fast = out_fast if isinstance(out_fast, (tuple, list)) else (out_fast,)
    out_readable = out_readable if isinstance(out_readable, (tuple, list)) else (out_readable,)
    for a, b in zip(out_fast, out_readable):
        torch.testing.assert_close(a, b)
    g = torch.Generator().manual_seed(3)
    cotangents = [torch.randn(o.shape, generator=g, dtype=o.dtype) for o in out_readable]
    params = list(params)
    readable_params = params if readable_params is None else list(readable_params)
    grads_fast = torch.autograd.grad(out_fast, list(inputs) + params, cotangents, allow_unused=True)
    grads_readable = torch.autograd.grad(out_readable, list(inputs) + readable_params, cotangents, allow_unused=True)
    for a, b in zip(grads_fast, grads_readable):
        assert (a is None) == (b is None)
        if a is not None:
            torch.testing.assert_close(a, b)


def readable_twin(module):
    """A deep copy of ``module`` with every layer in its readable form (same parameters)."""
    twin = copy.deepcopy(module)
    for m in twin.modules():
        if hasattr(m, "fast"):
            m.fast = None
    return twin


def warmed(module, seed=1):
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in module.parameters():
            p.add_(0.3 * torch.randn(p.shape, generator=g, dtype=p.dtype))
    return module


@pytest.mark.parametrize("use_edges", [False, True], ids=["points", "edges"])
@pytest.mark.parametrize("shuffle", [False, True], ids=["sorted", "interleaved"])
def test_slice_fast_equals_readable(use_edges, shuffle):
    torch.manual_seed(0)
    layer = warmed(EdgeAugmentedSlice(8, 5, use_edges=use_edges).double())
    sizes = [12, 7, 0, 9]
    index = torch.repeat_interleave(torch.arange(len(sizes)), torch.tensor(sizes))
    if shuffle:
        index = index[torch.randperm(index.numel())]
    x = torch.randn(index.numel(), 8, dtype=torch.float64, requires_grad=True)
    src = torch.randint(0, index.numel(), (40,))
    dst = torch.stack([torch.nonzero(index == index[i])[torch.randint(0, int((index == index[i]).sum()), ())][0]
                       for i in src.tolist()])   # edges within an instance
    edge_attr = torch.rand(40, 1, dtype=torch.float64, requires_grad=True)
    edges = (torch.stack([src, dst]), edge_attr) if use_edges else ()
    twin = readable_twin(layer)
    assert_same_function(lambda: layer(x, index, *edges), lambda: twin(x, index, *edges),
                         [x, edge_attr] if use_edges else [x], layer.parameters(), twin.parameters())


@pytest.mark.parametrize("sizes", [[[13]], [[6, 6], [6, 6]], [[9, 4, 0], [2, 5, 3], [0, 0, 7]], [[0, 0]] * 3],
                         ids=["one object, one scene", "equal runs", "unequal and empty runs", "no points at all"])
@pytest.mark.parametrize("stack_from", [1, 100], ids=["stacked", "object by object"])
def test_linear_encoder_slices_fast_equal_each_object_sliced_alone(sizes, stack_from):
    torch.manual_seed(0)
    slices = [warmed(EdgeAugmentedSlice(8, 5, fast=False).double(), seed=i) for i in range(len(sizes))]
    encoders = [torch.nn.Linear(3, 8).double() for _ in sizes]
    u = torch.randn(sum(map(sum, sizes)), 3, dtype=torch.float64, requires_grad=True)
    parts = u.split([sum(s) for s in sizes])
    index = [torch.repeat_interleave(torch.arange(len(s)), torch.tensor(s)) for s in sizes]
    segments = [Segments.of(i, dim_size=len(s)) for i, s in zip(index, sizes)]
    if len(sizes) >= FastPath(stack_min_objects=stack_from).stack_min_objects:
        fast_fn = lambda: EdgeAugmentedSlice.stacked_linear_slices(slices, encoders, parts, segments)
    else:
        fast_fn = lambda: torch.stack([m.linear_slice(e, p, seg)
                                       for m, e, p, seg in zip(slices, encoders, parts, segments)])
    readable = lambda: torch.stack([m(e(p), i, dim_size=len(s))[0]
                                    for m, e, p, i, s in zip(slices, encoders, parts, index, sizes)])
    assert fast_fn().shape == (len(sizes), len(sizes[0]), 5, 8)
    assert_same_function(fast_fn, readable, [u], [p for m in slices + encoders for p in m.parameters()])


def test_stacked_contacts_equal_each_contact_module_alone():
    torch.manual_seed(0)
    contacts = [warmed(ContactModule(16, heads=4), seed=i) for i in range(3)]
    g_a = torch.randn(3, 2, 5, 16, requires_grad=True)
    g_b = torch.randn(3, 2, 5, 16, requires_grad=True)
    assert_same_function(lambda: ContactModule.stacked(contacts, g_a, g_b),
                         lambda: torch.stack([c(a, b) for c, a, b in zip(contacts, g_a, g_b)]),
                         [g_a, g_b], [p for c in contacts for p in c.parameters()])


@pytest.mark.parametrize("stack_from", [1, 100], ids=["stacked", "one by one"])
def test_processor_fast_equals_readable(stack_from):
    torch.manual_seed(0)
    processor = warmed(UnisomaProcessor(16, 2, [(0, 1), (0, 2), (1, 2)], 2, heads=4,
                                        fast=FastPath(stack_min_contacts=stack_from)))
    deformable = [torch.randn(2, 5, 16, requires_grad=True) for _ in range(2)]
    rigid, loads = [torch.randn(2, 5, 16)], [torch.randn(2, 5, 16) for _ in range(2)]
    twin = readable_twin(processor)
    assert_same_function(lambda: processor(deformable, rigid, loads), lambda: twin(deformable, rigid, loads),
                         deformable, processor.parameters(), twin.parameters())


@pytest.mark.parametrize("block", [1 << 20, 3 * 11], ids=["one block", "blocks of 3 rows"])
@pytest.mark.parametrize("shape", [(7, 5), (2, 3, 5)])
def test_ffn_blocked_recomputation_equals_autograd(shape, block):
    torch.manual_seed(0)
    ffn = FFN(5, 11, 4, fast=FastPath(ffn_min_elements=0, ffn_block_elements=block)).double()
    x = torch.randn(*shape, dtype=torch.float64, requires_grad=True)
    assert type(ffn(x).grad_fn).__name__.startswith("_LinearGeluLinear")
    twin = readable_twin(ffn)
    assert_same_function(lambda: ffn(x), lambda: twin(x), [x], ffn.parameters(), twin.parameters())


def test_ffn_temporaries_reuse_one_buffer_per_thread_across_calls_of_any_size():
    torch.manual_seed(0)
    ffn = FFN(5, 11, 4, fast=FastPath(ffn_min_elements=0, ffn_block_elements=4 * 11))
    twin = readable_twin(ffn)
    mlp._workspace.__dict__.clear()      # what earlier tests left (other dtypes, larger blocks)
    buffers = []
    for rows in (9, 3, 9):   # a smaller call after a larger one takes a view of the larger buffer
        x = torch.randn(rows, 5, requires_grad=True)
        assert_same_function(lambda: ffn(x), lambda: twin(x), [x], ffn.parameters(), twin.parameters())
        buffers.append({key: buf.data_ptr() for key, buf in mlp._workspace.buffers.items()})
    assert buffers[0] == buffers[1] == buffers[2] and len(buffers[0]) == 2   # the GELU and its gradient

    seen = {}
    worker = threading.Thread(target=lambda: (ffn(torch.randn(9, 5, requires_grad=True)).sum().backward(),
                                              seen.update(mlp._workspace.buffers)))
    worker.start()
    worker.join()
    assert seen and not set(b.data_ptr() for b in seen.values()) & set(buffers[0].values())


def test_ffn_fast_form_refuses_a_second_derivative_which_the_readable_form_gives():
    torch.manual_seed(0)
    ffn = FFN(4, 16, 3, fast=FastPath(ffn_min_elements=0)).double()
    x = torch.randn(10, 4, dtype=torch.float64, requires_grad=True)
    (g,) = torch.autograd.grad(ffn(x).pow(2).sum(), x, create_graph=True)
    with pytest.raises(RuntimeError, match="once_differentiable|differentiate"):
        g.sum().backward()
    twin = readable_twin(ffn)
    assert torch.autograd.gradcheck(lambda t: torch.autograd.grad(twin(t).pow(2).sum(), t, create_graph=True)[0],
                                    (x.detach().requires_grad_(),))


def test_ffn_blocks_are_smaller_on_cpu_than_on_an_accelerator():
    width, path = 512, FastPath()
    cpu = _row_blocks(100_000, width, path.ffn_block_elements)
    gpu = _row_blocks(100_000, width, path.ffn_block_elements_accelerator)
    for blocks in (cpu, gpu):   # the blocks tile the rows, in order
        assert blocks[0].start == 0 and blocks[-1].stop == 100_000
        assert all(a.stop == b.start for a, b in zip(blocks, blocks[1:]))
    assert cpu[0].stop == path.ffn_block_elements // width < gpu[0].stop


def test_ffn_takes_the_plain_path_on_a_few_rows_and_the_blocked_one_on_many():
    ffn, limit = FFN(8, 64, 8), FastPath().ffn_min_elements
    few = ffn(torch.randn(limit // 64, 8, requires_grad=True))
    many = ffn(torch.randn(limit // 64 + 1, 8, requires_grad=True))
    assert not type(few.grad_fn).__name__.startswith("_LinearGeluLinear")
    assert type(many.grad_fn).__name__.startswith("_LinearGeluLinear")


def test_ffn_under_cpu_autocast_pads_rows_to_a_bucket_without_changing_them():
    torch.manual_seed(0)
    bucket = 64
    ffn = FFN(8, 16, 4, fast=FastPath(autocast_row_bucket=bucket))
    x = torch.randn(bucket + 5, 8, requires_grad=True)
    seen = []
    ffn.lin1.register_forward_hook(lambda m, args, out: seen.append(args[0].size(0)))
    twin = readable_twin(ffn)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        assert_same_function(lambda: ffn(x), lambda: twin(x), [x], ffn.parameters(), twin.parameters())
    assert seen[0] == 2 * bucket


def test_slice_and_decoder_compute_in_float32_under_autocast():
    from torch_unisoma.nn import SliceDecoder
    torch.manual_seed(0)
    m, decoder = EdgeAugmentedSlice(8, 4), SliceDecoder(8, 3, mlp_ratio=2)
    x = torch.randn(10, 8)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        tokens_ac, w_ac = m(x.bfloat16())
        out = decoder(tokens_ac, w_ac, x.bfloat16())
    assert tokens_ac.dtype == w_ac.dtype == torch.float32
    torch.testing.assert_close(w_ac, m(x.bfloat16().float())[1])
    assert out.dtype == torch.bfloat16                 # the FFNs still run in autocast's dtype


MANY = SceneSchema(deformable=["a"], rigid=[f"r{i}" for i in range(4)] + ["free"], loads=["r0", "r1", "r2"],
                   contacts=[("a", f"r{i}") for i in range(4)])


@pytest.mark.parametrize("schema", [STAMP, MANY], ids=["stamp", "4 rigids, 3 loads, a rigid in no contact"])
def test_unisoma_fast_equals_readable_on_a_batch(schema):
    torch.manual_seed(0)
    model = warmed(Unisoma(schema, IN_CHANNELS, 3, hidden_channels=16, num_slices=4, heads=2, mlp_ratio=2,
                           fast=FastPath(ffn_min_elements=0)).double())
    twin = readable_twin(model)
    batch = Batch.from_data_list([scene(schema, seed) for seed in range(3)])
    for store in batch.stores:
        for key, value in store.items():
            if torch.is_tensor(value) and value.is_floating_point():
                store[key] = value.double()
    assert_same_function(lambda: model(batch), lambda: twin(batch), [], model.parameters(), twin.parameters())


def test_fast_option_is_saved_and_restored():
    model = Unisoma(STAMP, IN_CHANNELS, 3, hidden_channels=16, num_slices=4, heads=2,
                    fast=FastPath(stack_min_contacts=2))
    assert model.config()["fast"] == dict(FastPath(stack_min_contacts=2).to_dict())
    assert Unisoma(STAMP, IN_CHANNELS, 3, fast=False).config()["fast"] is False
    rebuilt = Unisoma(**{**model.config(), "schema": STAMP})
    assert rebuilt.fast == FastPath(stack_min_contacts=2)
    with pytest.raises(TypeError, match="fast must be"):
        Unisoma(STAMP, IN_CHANNELS, 3, fast="yes")


def test_a_named_option_wins_over_the_shorthand_and_setting_fast_sets_them_again():
    slicer = EdgeAugmentedSlice(8, 5, fold_maps=False)
    assert (slicer.fold_maps, slicer.stack_objects_from, slicer.fast) == (False, 3, None)
    assert EdgeAugmentedSlice(8, 5, fast=False, stack_objects_from=2).stack_objects_from == 2
    contact = ContactModule(16, heads=4, stack_contacts_from=False)
    assert contact.stack_contacts_from is False and contact.fast is None
    ffn = FFN(5, 11, 4, fast=False, recompute_gelu=True)
    assert (ffn.recompute_gelu, ffn.pad_autocast_rows) == (True, False) and ffn.fast == FastPath()
    slicer.fast = True
    assert (slicer.fold_maps, slicer.stack_objects_from) == (True, FastPath().stack_min_objects)
    slicer.fast = FastPath(stack_min_objects=7)
    assert slicer.stack_objects_from == 7 and slicer.fast.stack_min_objects == 7
    ffn.fast = False
    assert (ffn.recompute_gelu, ffn.pad_autocast_rows, ffn.fast) == (False, False, None)


def test_a_named_rewrite_runs_beside_fast_false():
    torch.manual_seed(0)
    ffn = FFN(5, 11, 4, fast=False, recompute_gelu=True).double()
    ffn._fast = FastPath(ffn_min_elements=0)             # every call large enough for the rewrite
    x = torch.randn(7, 5, dtype=torch.float64, requires_grad=True)
    assert type(ffn(x).grad_fn).__name__.startswith("_LinearGeluLinear")
    assert type(FFN(5, 11, 4, fast=False).double()(x).grad_fn).__name__ == "AddmmBackward0"


@pytest.mark.parametrize("stack_from", [2, 3, False], ids=["stacked from 2", "from 3: alone", "never"])
def test_the_slices_choose_their_form_for_objects_of_one_kind(stack_from, monkeypatch):
    torch.manual_seed(0)
    sizes = [[9, 4], [2, 5]]
    slices = [warmed(EdgeAugmentedSlice(8, 5, stack_objects_from=stack_from).double(), seed=i) for i in range(2)]
    encoders = [torch.nn.Linear(3, 8).double() for _ in sizes]
    u = [torch.randn(sum(s), 3, dtype=torch.float64) for s in sizes]
    index = [torch.repeat_interleave(torch.arange(len(s)), torch.tensor(s)) for s in sizes]
    ptr = [torch.tensor([0] + s).cumsum(0) for s in sizes]
    stacked, calls = EdgeAugmentedSlice.__dict__["stacked_linear_slices"].__func__, []

    def counting(*args):
        calls.append(len(args[0]))
        return stacked(*args)

    monkeypatch.setattr(EdgeAugmentedSlice, "stacked_linear_slices", staticmethod(counting))
    tokens = EdgeAugmentedSlice.slice_objects(slices, encoders, u, index, ptr)
    assert calls == ([2] if stack_from == 2 else [])
    readable = [readable_twin(s)(e(x), i, ptr=p)[0] for s, e, x, i, p in zip(slices, encoders, u, index, ptr)]
    for a, b in zip(tokens, readable):
        torch.testing.assert_close(a, b)


@pytest.mark.parametrize("stack_from", [3, 4, False], ids=["stacked", "below the threshold", "never"])
def test_the_contact_modules_choose_their_form(stack_from):
    torch.manual_seed(0)
    contacts = [warmed(ContactModule(16, heads=4, stack_contacts_from=stack_from), seed=i) for i in range(3)]
    solids = [torch.randn(2, 5, 16) for _ in range(3)]
    pairs = [(0, 1), (0, 2), (1, 2)]
    out = ContactModule.constraints(contacts, solids, pairs)
    assert torch.is_tensor(out) == (stack_from == 3)
    for got, (c, (a, b)) in zip(out, zip(contacts, pairs)):
        torch.testing.assert_close(got, c(solids[a], solids[b]))
    assert ContactModule.constraints([], solids, []) == []
