import pytest
import torch

from torch_unisoma.nn.segment import Segments, pad_segments

g = torch.Generator().manual_seed(0)


def per_segment(index, num_segments, fn):
    return [fn(index == s) for s in range(num_segments)]


def segments_of(index, num_segments, how):
    """The three ways a layer gets its segments: validated (one host read), trusted
    (``dim_size``: nothing read) and from a device ``ptr`` (nothing read; built here as
    the ptr branch builds it, since a CPU ``ptr`` is read for free)."""
    if how == "validated":
        return Segments.of(index)
    if how == "dim_size":
        return Segments.of(index, dim_size=num_segments)
    counts = torch.bincount(index, minlength=num_segments)
    return Segments(index=index, counts=counts, num_segments=num_segments, num_rows=index.numel(), sorted=True)


@pytest.mark.parametrize("sizes", [[17], [9, 9, 9], [5, 0, 12, 3], [0, 0], [1, 40, 2, 3, 0, 1]],
                         ids=["one", "equal", "unequal", "empty", "one large"])
@pytest.mark.parametrize("shuffled", [False, True], ids=["sorted", "unsorted"])
@pytest.mark.parametrize("how", ["validated", "dim_size", "device ptr"])
def test_segment_products_equal_the_per_instance_products(sizes, shuffled, how):
    if how == "device ptr" and shuffled:
        pytest.skip("a ptr describes a sorted index")
    index = torch.repeat_interleave(torch.arange(len(sizes)), torch.tensor(sizes))
    if shuffled:
        index = index[torch.randperm(index.numel(), generator=g)]
    w, x = torch.rand(index.numel(), 4, generator=g), torch.randn(index.numel(), 6, generator=g)
    tokens = torch.randn(len(sizes), 4, 6, generator=g)
    seg = segments_of(index, len(sizes), how)
    if how == "validated" and sum(sizes):
        assert seg.sizes == sizes[:int(index.max()) + 1] and seg.sorted == bool((index[1:] >= index[:-1]).all())
    num = seg.num_segments
    expected = torch.stack(per_segment(index, num, lambda m: w[m].t() @ x[m])) if num else torch.zeros(0, 4, 6)
    torch.testing.assert_close(seg.outer(w, x), expected)
    sums = torch.stack(per_segment(index, num, lambda m: x[m].sum(0))) if num else torch.zeros(0, 6)
    torch.testing.assert_close(seg.sum(x), sums)
    expanded = torch.empty(index.numel(), 6)
    for s in range(num):
        expanded[index == s] = w[index == s] @ tokens[s]
    torch.testing.assert_close(seg.expand(w, tokens[:num]), expanded)


def test_many_graphs_take_a_fixed_number_of_blocks_and_at_most_about_twice_the_rows():
    sizes = torch.randint(20, 61, (256,), generator=g)
    index = torch.repeat_interleave(torch.arange(256), sizes)
    seg = Segments.of(index, dim_size=256)
    per_block, num_blocks, pos, block_of, _ = seg._layout(index.device)
    assert num_blocks * per_block <= 2 * index.numel() + 256 * per_block
    assert pos.unique().numel() == index.numel()                    # every row its own place
    assert (block_of[pos // per_block] == index).all()              # ... in a block of its own instance


def test_ptr_gives_the_sizes_without_counting():
    index = torch.tensor([0, 0, 1, 1, 1])
    seg = Segments.of(index, ptr=torch.tensor([0, 2, 5]))
    assert seg.sizes == [2, 3] and seg.sorted


@pytest.mark.parametrize("index, match", [(torch.tensor([0, -1]), "non-negative instance ids, got -1"),
                                          (torch.tensor([0.0, 1.0]), r"integer instance ids \(torch.long\)"),
                                          (torch.tensor([[0, 1]]), r"shape \[N\]")])
def test_bad_index_is_named(index, match):
    with pytest.raises(ValueError, match=match):
        Segments.of(index, name="Layer: index")


def test_pad_segments_lays_runs_out_equally_and_masks_the_padding():
    x = torch.arange(10.0).view(5, 2)
    padded, mask = pad_segments(x, [3, 0, 2])
    assert padded.shape == (3, 3, 2) and mask.shape == (3, 3, 1)
    torch.testing.assert_close(padded[0], x[:3])
    assert padded[1].abs().sum() == 0 and mask[1].sum() == 0
    torch.testing.assert_close(padded[2, :2], x[3:])
    assert mask.view(-1).tolist() == [1, 1, 1, 0, 0, 0, 1, 1, 0]
    view, none = pad_segments(x[:4], [2, 2])
    assert none is None and view.data_ptr() == x.data_ptr()
