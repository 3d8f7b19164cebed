r"""The layers as a PyG user meets them: stacked as deep as a conv in PyG's GIN
pipeline, inputs of the wrong dtype or edges across graphs named, a cost that does
not grow with the number of graphs, and ``torch.compile(fullgraph=True)``."""
import pytest
import torch

from helpers import benchmark_module
from torch_unisoma.nn import (AdaptiveAllocation, ContactModule, DeformationModule, EdgeAugmentedSlice, FFN, FastPath,
                              SliceAttention, SliceDecoder, TokenAttention, UnisomaProcessor)


# --- stacking: PyG's GIN example with SliceAttention in the conv's place -----------------
pipelines = benchmark_module("pyg_pipelines")
many_graphs = benchmark_module("many_graphs")


def test_five_stacked_layers_train_in_gins_pipeline_where_the_authors_form_does_not():
    # PyG's examples/gin.py model (5 convs, add pooling, an MLP head), 100 steps at lr 3e-3
    gin = pipelines.train("gin", "conv", 3e-3, seed=0, steps=100)["final"]
    stacked = pipelines.train("gin", "slice_attention", 3e-3, seed=0, steps=100)["final"]
    authors = pipelines.train("gin", "slice_attention", 3e-3, seed=0, steps=100, **pipelines.AUTHORS)["final"]
    assert stacked <= 1.5 * gin, (stacked, gin)
    assert authors > 0.6, authors           # chance is ln 2 = 0.69: the reason for the options


def test_five_stacked_layers_train_at_gins_own_learning_rate():
    # the example's lr 1e-2: with the token attention at full gain this seed ends at 2.2x GINConv's loss
    gin = pipelines.train("gin", "conv", 1e-2, seed=1, steps=100)["final"]
    stacked = pipelines.train("gin", "slice_attention", 1e-2, seed=1, steps=100)["final"]
    assert stacked <= 1.5 * gin, (stacked, gin)


def test_the_attention_gain_scales_the_attention_branch_alone():
    torch.manual_seed(0)
    full, slow = TokenAttention(8, heads=2), TokenAttention(8, heads=2, gain=0.1)
    slow.load_state_dict(full.state_dict())
    z = torch.randn(3, 4, 8)
    torch.testing.assert_close(slow(z) - z, 0.1 * (full(z) - z))
    # the fast form of a processor's contacts keeps each module's own gain
    torch.testing.assert_close(TokenAttention.stacked([full, slow], torch.stack([z, z])),
                               torch.stack([full(z), slow(z)]))
    assert SliceAttention(8, 8, hidden_channels=8, num_slices=4, heads=2).attn.gain == 0.1
    assert SliceAttention(8, 8, hidden_channels=8, num_slices=4, heads=2, init="authors").attn.gain == 1.0
    assert SliceAttention(8, 8, hidden_channels=8, num_slices=4, heads=2, attention_gain=0.5).attn.gain == 0.5
    with pytest.raises(ValueError, match="gain"):
        TokenAttention(8, heads=2, gain=0.0)


def test_the_residual_keeps_the_input_and_the_scaled_init_its_scale():
    torch.manual_seed(0)
    x, index = torch.randn(400, 32), torch.repeat_interleave(torch.arange(10), 40)
    same = SliceAttention(32, 32, hidden_channels=32, num_slices=8, heads=4, norm=None)
    wider = SliceAttention(32, 48, hidden_channels=32, num_slices=8, heads=4, norm=None)
    authors = SliceAttention(32, 32, hidden_channels=32, num_slices=8, heads=4, norm=None, residual=False,
                             init="authors")
    assert same.residual and not wider.residual
    assert 0.3 < (same(x, index) - x).std() / x.std() < 3
    assert 0.3 < wider(x, index).std() / x.std() < 3
    assert authors(x, index).std() / x.std() < 0.05


# --- a local branch: the conv a layer replaces, kept beside the slices --------------------
class Shift(torch.nn.Module):
    """A conv with a known output: each edge's target gets its source's x, mapped to 5."""

    def __init__(self) -> None:
        super().__init__()
        self.lin = torch.nn.Linear(6, 5)

    def forward(self, x, edge_index):
        return torch.zeros(x.size(0), 5).index_add_(0, edge_index[1], self.lin(x)[edge_index[0]])


def test_the_local_branch_adds_its_convs_output_before_the_norm():
    torch.manual_seed(0)
    options = dict(hidden_channels=8, num_slices=4, heads=2, norm=None)
    alone = SliceAttention(6, 5, **options)
    local = SliceAttention(6, 5, conv=Shift(), **options)
    local.load_state_dict(alone.state_dict(), strict=False)
    x, index = torch.randn(7, 6), torch.tensor([0, 0, 0, 0, 1, 1, 1])
    edge_index = torch.tensor([[0, 1, 2, 4, 5], [1, 2, 3, 5, 6]])
    torch.testing.assert_close(local(x, index, edge_index) - alone(x, index), local.conv(x, edge_index))
    assert "conv=Shift" in repr(local) and "conv.lin.weight" in local.state_dict()
    with pytest.raises(ValueError, match=r"local branch conv=Shift needs edge_index"):
        local(x, index)
    with pytest.raises(ValueError, match=r"edge 0 \(3 -> 4\) joins instance 0 to instance 1"):
        local(x, index, torch.tensor([[3], [4]]))
    wrong = SliceAttention(6, 7, conv=Shift(), **options)
    with pytest.raises(ValueError, match=r"must give \[N, 7\] = \[7, 7\], got \[7, 5\]"):
        wrong(x, index, edge_index)


def test_the_local_branch_keeps_its_own_init_and_the_slices_theirs():
    torch.manual_seed(0)
    conv = Shift()
    layer = SliceAttention(6, 5, hidden_channels=8, num_slices=4, heads=2, conv=conv)
    bias = conv.lin.bias.detach().clone()
    assert bias.abs().sum() > 0                       # PyTorch's init; the scaled init zeroes biases
    assert layer.lin_in.bias.abs().sum() == 0
    layer.reset_parameters()                          # a conv without reset_parameters keeps its weights
    torch.testing.assert_close(conv.lin.bias, bias)
    # the slices' branch starts at zero: without norm or residual the layer starts as its conv
    start = SliceAttention(6, 5, hidden_channels=8, num_slices=4, heads=2, norm=None, conv=Shift())
    x, edge_index = torch.randn(7, 6), torch.tensor([[0, 1, 2, 4, 5], [1, 2, 3, 5, 6]])
    index = torch.tensor([0, 0, 0, 0, 1, 1, 1])
    torch.testing.assert_close(start(x, index, edge_index), start.conv(x, edge_index))
    start.decoder.head.lin2.weight.data.normal_()     # and the slices add what they learn
    assert not torch.allclose(start(x, index, edge_index), start.conv(x, edge_index))


# --- typed inputs ---------------------------------------------------------------------------
def f64(shape):
    return torch.randn(*shape, dtype=torch.float64)


TOKENS = [torch.randn(2, 4, 8) for _ in range(3)]
DTYPE_CASES = [
    ("slice edge_attr", lambda: EdgeAugmentedSlice(8, 4, use_edges=True),
     lambda: (torch.randn(5, 8), None, torch.tensor([[0, 1], [1, 2]]), f64((2, 1))), "edge_attr is torch.float64"),
    ("slice x", lambda: EdgeAugmentedSlice(8, 4), lambda: (f64((5, 8)),), "x is torch.float64"),
    ("slice attention x", lambda: SliceAttention(6, 5, hidden_channels=8, num_slices=4, heads=2),
     lambda: (torch.randn(5, 6, dtype=torch.bfloat16),), "x is torch.bfloat16"),
    ("slice attention edge_attr",
     lambda: SliceAttention(6, 5, hidden_channels=8, num_slices=4, heads=2, use_edges=True),
     lambda: (torch.randn(5, 6), None, torch.tensor([[0, 1], [1, 2]]), f64((2, 1))), "edge_attr is torch.float64"),
    ("decoder tokens", lambda: SliceDecoder(8, 3),
     lambda: (f64((1, 4, 8)), torch.rand(5, 4), torch.randn(5, 8)), "tokens is torch.float64"),
    ("decoder weights", lambda: SliceDecoder(8, 3),
     lambda: (torch.randn(1, 4, 8), f64((5, 4)), torch.randn(5, 8)), "weights is torch.float64"),
    ("attention", lambda: TokenAttention(8, heads=2), lambda: (f64((2, 4, 8)),), "z is torch.float64"),
    ("contact", lambda: ContactModule(8, heads=2), lambda: (TOKENS[0], f64((2, 4, 8))), "g_b is torch.float64"),
    ("allocation", lambda: AdaptiveAllocation(8), lambda: ([TOKENS[0], f64((2, 4, 8))],),
     r"interactions\[1\] is torch.float64"),
    ("deformation", lambda: DeformationModule(8, heads=2, num_loads=1, num_contacts=1),
     lambda: ([f64((2, 4, 8))], [TOKENS[1]], TOKENS[2]), r"loads\[0\] is torch.float64"),
    ("processor", lambda: UnisomaProcessor(8, 1, [(0, 1)], 1, heads=2),
     lambda: ([TOKENS[0]], [f64((2, 4, 8))], [TOKENS[2]]), r"rigid\[0\] is torch.float64"),
    ("ffn", lambda: FFN(8, 16, 4), lambda: (f64((3, 8)),), "x is torch.float64"),
]


@pytest.mark.parametrize("make, args, match", [c[1:] for c in DTYPE_CASES], ids=[c[0] for c in DTYPE_CASES])
def test_a_floating_input_of_another_dtype_than_the_weights_is_named(make, args, match):
    with pytest.raises(ValueError, match=rf"{match}, the layer's weights are torch.float32"):
        make()(*args())


def test_under_autocast_low_precision_inputs_run_and_float64_is_named():
    layer = SliceAttention(6, 5, hidden_channels=8, num_slices=4, heads=2, use_edges=True).eval()
    edge_index = torch.tensor([[0, 1, 2], [1, 2, 0]])
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = layer(torch.randn(5, 6, dtype=torch.bfloat16), None, edge_index, torch.rand(3, 1))
        assert torch.isfinite(out.float()).all()
        with pytest.raises(ValueError, match="x is torch.float64, the layer's weights are torch.float32 under"):
            layer(f64((5, 6)), None, edge_index, torch.rand(3, 1))
        with pytest.raises(ValueError, match="edge_attr is torch.float64"):
            layer(torch.randn(5, 6), None, edge_index, f64((3, 1)))


def test_float64_layers_take_float64_inputs():
    layer = SliceAttention(6, 5, hidden_channels=8, num_slices=4, heads=2, use_edges=True).double().eval()
    out = layer(f64((5, 6)), None, torch.tensor([[0, 1], [1, 2]]), f64((2, 1)))
    assert out.dtype == torch.float64


# --- edges that join graphs --------------------------------------------------------------
def test_an_edge_joining_two_graphs_is_named():
    layer = SliceAttention(6, 5, hidden_channels=8, num_slices=4, heads=2, use_edges=True)
    index = torch.tensor([0, 0, 0, 1, 1])
    edge_index = torch.tensor([[0, 1, 2, 3], [1, 2, 3, 4]])           # edge 2 goes from graph 0 to graph 1
    with pytest.raises(ValueError, match=r"edge 2 \(2 -> 3\) joins instance 0 to instance 1"):
        layer(torch.randn(5, 6), index, edge_index, torch.rand(4, 1))
    with pytest.raises(ValueError, match=r"point ids outside \[0, 5\)"):
        layer(torch.randn(5, 6), index, torch.tensor([[0, 7], [1, 1]]), torch.rand(2, 1))


def test_a_conv_style_call_with_edge_index_in_the_batchs_place_is_named():
    layer = SliceAttention(6, 5, hidden_channels=8, num_slices=4, heads=2, use_edges=True)
    x, edge_index = torch.randn(5, 6), torch.tensor([[0, 1, 2], [1, 2, 3]])
    with pytest.raises(ValueError, match=r"index has the shape of an edge_index \[2, 3\].*edge_index=\.\.\."):
        layer(x, edge_index)                                # conv(x, edge_index), as PyG's convs take it
    assert layer(x, edge_index=edge_index, edge_attr=torch.rand(3, 1)).shape == (5, 5)   # by name, it runs


# --- a cost that does not grow with the number of graphs -----------------------------------
def batch_of(num_graphs, channels=16):
    """x, index, edge_index, edge_attr of graphs of 20-60 points (the benchmark's batch)."""
    return many_graphs.batch(num_graphs, channels, one_graph=False)


@pytest.mark.parametrize("use_edges", [False, True], ids=["points", "edges"])
def test_a_step_takes_the_same_operators_for_8_graphs_as_for_256(use_edges):
    # the FFN's blocked form goes by rows, not graphs (FastPath.ffn_min_elements): held off here
    layer = SliceAttention(16, 16, hidden_channels=16, num_slices=4, heads=2, use_edges=use_edges,
                           fast=FastPath(ffn_min_elements=1 << 40))
    counts = []
    for num_graphs in (8, 256):
        x, index, edge_index, edge_attr = batch_of(num_graphs)
        edges = (edge_index, edge_attr) if use_edges else ()
        layer.zero_grad(set_to_none=True)      # the first gradient is a copy, later ones an add
        counter = many_graphs.OperatorCount()
        with counter:
            layer(x, index, *edges, dim_size=num_graphs).square().sum().backward()
        counts.append(counter.count)
    assert counts[0] == counts[1], counts


@pytest.mark.parametrize("use_edges", [False, True], ids=["points", "edges"])
def test_fullgraph_compile_takes_the_layer_given_dim_size(use_edges):
    layer = SliceAttention(16, 16, hidden_channels=16, num_slices=4, heads=2, use_edges=use_edges)
    x, index, edge_index, edge_attr = batch_of(6)
    edges = (edge_index, edge_attr) if use_edges else ()
    eager = layer(x, index, *edges)
    grad_eager, = torch.autograd.grad(eager.square().sum(), x)
    compiled = torch.compile(layer, fullgraph=True, backend="aot_eager")(x, index, *edges, dim_size=6)
    torch.testing.assert_close(compiled, eager, atol=1e-5, rtol=1e-4)
    grad_compiled, = torch.autograd.grad(compiled.square().sum(), x)
    torch.testing.assert_close(grad_compiled, grad_eager, atol=1e-5, rtol=1e-4)
