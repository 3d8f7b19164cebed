import pytest
import torch

from torch_unisoma.nn.segment import Segments, pad_segments

g = torch.Generator().manual_seed(0)


def per_segment(index, num_segments, fn):
    return [fn(index == s) for s in range(num_segments)]


@pytest.mark.parametrize("sizes", [[17], [9, 9, 9], [5, 0, 12, 3], [0, 0]], ids=["one", "equal", "unequal", "empty"])
@pytest.mark.parametrize("shuffled", [False, True], ids=["sorted", "unsorted"])
def test_segment_products_equal_the_per_instance_products(sizes, shuffled):
    index = torch.repeat_interleave(torch.arange(len(sizes)), torch.tensor(sizes))
    if shuffled:
        index = index[torch.randperm(index.numel(), generator=g)]
    w, x = torch.rand(index.numel(), 4, generator=g), torch.randn(index.numel(), 6, generator=g)
    tokens = torch.randn(len(sizes), 4, 6, generator=g)
    seg = Segments.of(index, dim_size=len(sizes))
    assert seg.sizes == sizes and (seg.perm is None) == bool((index[1:] >= index[:-1]).all())
    expected = torch.stack(per_segment(index, len(sizes), lambda m: w[m].t() @ x[m]))
    torch.testing.assert_close(seg.outer(w, x), expected)
    torch.testing.assert_close(seg.sum(x), torch.stack(per_segment(index, len(sizes), lambda m: x[m].sum(0))))
    expanded = torch.empty(index.numel(), 6)
    for s in range(len(sizes)):
        expanded[index == s] = w[index == s] @ tokens[s]
    torch.testing.assert_close(seg.expand(w, tokens), expanded)


def test_ptr_gives_the_sizes_without_counting():
    index = torch.tensor([0, 0, 1, 1, 1])
    seg = Segments.of(index, ptr=torch.tensor([0, 2, 5]))
    assert seg.sizes == [2, 3] and seg.perm is None


@pytest.mark.parametrize("index, match", [(torch.tensor([0, 3]), r"outside \[0, 2\)"),
                                          (torch.tensor([0, -1]), "instance ids"),
                                          (torch.tensor([[0, 1]]), r"shape \[N\]")])
def test_bad_index_is_named(index, match):
    with pytest.raises(ValueError, match=match):
        Segments.of(index, dim_size=2, name="Layer: index")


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
