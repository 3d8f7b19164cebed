import pytest
import torch
from torch_geometric.data import Batch

from helpers import IN_CHANNELS, PLATE, STAMP, scene
from torch_unisoma import validate_scene
from torch_unisoma.data import MESH_EDGE


def test_a_good_scene_and_a_good_batch_pass():
    validate_scene(scene(STAMP), STAMP, in_channels=IN_CHANNELS, out_channels=3, require_edges=True)
    validate_scene(Batch.from_data_list([scene(STAMP, seed=s) for s in range(3)]), STAMP, require_edges=True)


def _set(node_type, field, fn):
    def mutate(d):
        d[node_type][field] = fn(d[node_type][field])
    return mutate


def _nan_in(node_type, field, object_id):
    def mutate(d):
        rows = (d[node_type].object_id == object_id).nonzero().view(-1)
        d[node_type][field][rows[3], 0] = float("nan")
    return mutate


def _del(node_type, field):
    def mutate(d):
        del d[node_type][field]
    return mutate


def _cross_edge(d):
    oid = d["deformable"].object_id
    a, b = int((oid == 0).nonzero()[0]), int((oid == 1).nonzero()[0])
    d[MESH_EDGE].edge_index[:, 0] = torch.tensor([a, b])


CASES = [
    (lambda d: d.__delitem__("load"), "no node type 'load'"),
    (_del("rigid", "pos"), r"data\['rigid'\].pos is missing"),
    (_del("deformable", "object_id"), r"data\['deformable'\].object_id is missing"),
    (_set("rigid", "x", lambda x: x[:, :2]), r"data\['rigid'\].x: expected width 3, got 2"),
    (_set("deformable", "pos", lambda x: x[:, :2]), r"data\['deformable'\].pos: expected shape \[N=\d+, 3\]"),
    (_set("load", "object_id", lambda o: o + 1), r"data\['load'\].object_id: values must lie in \[0, 2\)"),
    (_set("deformable", "object_id", lambda o: torch.zeros_like(o)), "deformable object 'rubber' has no points"),
    (_set("deformable", "object_id", lambda o: o.float()), "expected a long tensor"),
    (_nan_in("deformable", "x", 1), r"data\['deformable'\].x: NaN or Inf at row \d+ in deformable object 'rubber'"),
    (_nan_in("rigid", "pos", 1), r"data\['rigid'\].pos: NaN or Inf .* rigid object 'die2'"),
    (_nan_in("load", "x", 0), r"data\['load'\].x: NaN or Inf .* load 0 \(from 'die1'\)"),
    (_nan_in("deformable", "y", 0), r"data\['deformable'\].y: NaN or Inf .* 'metal'"),
    (_set("deformable", "y", lambda y: y[:, :2]), r"data\['deformable'\].y: expected width 3, got 2"),
    (lambda d: d.__delitem__(MESH_EDGE), "edge_index is missing"),
    (_cross_edge, "joins deformable object 'metal' and deformable object 'rubber'"),
    (lambda d: d[MESH_EDGE].__setattr__("edge_attr", d[MESH_EDGE].edge_attr[:5]), r"edge_attr: expected shape \[E="),
    (lambda d: d[MESH_EDGE].__setattr__("edge_index", d[MESH_EDGE].edge_index + 10_000), "edge_index: values must lie"),
]


@pytest.mark.parametrize("mutate, message", CASES)
def test_each_error_names_node_type_object_and_field(mutate, message):
    data = scene(STAMP)
    mutate(data)
    with pytest.raises(ValueError, match=message):
        validate_scene(data, STAMP, in_channels=IN_CHANNELS, out_channels=3, require_edges=True)


def test_an_object_missing_from_one_scene_of_a_batch_is_named():
    full = scene(PLATE, seed=0)
    no_tool = scene(PLATE, seed=1)
    no_tool["rigid"].x = no_tool["rigid"].x[:0]
    no_tool["rigid"].pos = no_tool["rigid"].pos[:0]
    no_tool["rigid"].object_id = no_tool["rigid"].object_id[:0]
    with pytest.raises(ValueError, match="rigid object 'indenter' has no points in scene 1"):
        validate_scene(Batch.from_data_list([full, no_tool]), PLATE)


def test_not_heterodata_is_a_type_error():
    with pytest.raises(TypeError):
        validate_scene({"deformable": None}, PLATE)


def test_validation_changes_nothing():
    data = scene(STAMP)
    before = {(nt, k): v.clone() for nt in data.node_types for k, v in data[nt].items()}
    data["deformable"].x[0, 0] = float("inf")
    with pytest.raises(ValueError):
        validate_scene(data, STAMP)
    for (nt, k), v in before.items():
        if (nt, k) != ("deformable", "x"):
            assert torch.equal(data[nt][k], v)


def test_a_solid_far_from_the_origin_in_float32_is_warned_about():
    data = scene(STAMP)
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        validate_scene(data, STAMP)                                  # near the origin: no warning
    rubber = data["deformable"].object_id == 1
    data["deformable"].pos[rubber] += 1e5
    with pytest.warns(UserWarning, match=r"deformable object 'rubber' lies .* times its size from the origin"):
        validate_scene(data, STAMP)
