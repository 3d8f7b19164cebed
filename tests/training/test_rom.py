r"""The engineer's reference (POD + GP): exact where the fields are what it assumes, mapped
onto a reference mesh where the meshes differ but the shape does not, and a one-line
reason where neither holds."""
import pytest
import torch
from torch_geometric.data import Batch

from torch_unisoma.data import Quantity, SceneSchema, design_vector, make_scene
from torch_unisoma.training import NotApplicable, ReducedOrderModel

pytest.importorskip("sklearn")

SCHEMA = SceneSchema(deformable=["block"], rigid=["punch"], loads=["punch"], contacts=[("block", "punch")])
QUANTITIES = [Quantity("displacement", (0, 1, 2)), Quantity("stress", (3,))]
FAST = dict(modes=(1, 2, 4), kernels=("rbf",))


def block(g: torch.Generator, cells=(6, 6, 3), noise: bool = False, shuffle: bool = False):
    r"""A block of ``cells`` hexahedra, its size drawn, pressed at its centre to a drawn depth:
    the displacement is the depth times one fixed pattern in the block's own coordinates (one
    POD mode, its coefficient linear in the design), the stress proportional to it."""
    size = 1.0 + 0.5 * torch.rand(3, generator=g, dtype=torch.float64)
    axes = [torch.linspace(0, float(s), n + 1, dtype=torch.float64) for s, n in zip(size, cells)]
    pos = torch.stack(torch.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    depth = 0.05 + 0.1 * float(torch.rand(1, generator=g))
    unit = pos / size
    pattern = torch.exp(-(unit[:, :2] - 0.5).square().sum(1) / 0.2) * unit[:, 2]
    u = torch.zeros_like(pos)
    u[:, 2] = -depth * pattern
    stress = torch.rand(len(pos), 1, generator=g, dtype=torch.float64) if noise else 100 * depth * pattern[:, None]
    tool = torch.tensor([size[0] / 2, size[1] / 2, size[2] + 0.1], dtype=torch.float64) + 0.05 * torch.randn(
        20, 3, generator=g, dtype=torch.float64)
    load = torch.cat([tool, torch.tensor([0.0, 0.0, -depth], dtype=torch.float64).expand(20, 3)], 1)
    data = make_scene(SCHEMA, [pos.float()], [tool.float()], [load.float()], targets=[torch.cat([u, stress], 1).float()])
    if shuffle:            # a scene may list its nodes in any order: node_id says the file's
        perm = torch.randperm(len(pos), generator=g)
        data["deformable"].node_id = perm
        for key in ("x", "pos", "y", "object_id"):
            data["deformable"][key] = data["deformable"][key][perm]
    return data


def relative(pred, true):
    return float((pred - true).norm() / true.norm())


def scenes(count, seed, **kwargs):
    g = torch.Generator().manual_seed(seed)
    return [block(g, **kwargs) for _ in range(count)]


def test_the_design_vector_holds_the_boxes_the_tools_and_their_motion():
    data = scenes(1, 0)[0]
    z = design_vector(data, SCHEMA)
    assert z.shape == (6 + 6 + 3,) and z.dtype == torch.float64
    assert torch.allclose(z[12:], data["load"].x[:, 3:6].double().mean(0))       # the punch's motion
    assert torch.allclose(z[3:6], data["deformable"].pos.double().amax(0))        # the block's highest corner


def test_on_a_shared_mesh_the_rom_recovers_a_field_its_modes_span():
    train, val, test = scenes(12, 0, shuffle=True), scenes(4, 1, shuffle=True), scenes(4, 2, shuffle=True)
    rom = ReducedOrderModel.fit(train, val, SCHEMA, QUANTITIES, **FAST)
    assert rom.layout == {"block": "shared"} and rom.floor["block"] == {"displacement": 0.0, "stress": 0.0}
    for data in test:
        pred, y = rom.predict(data), data["deformable"].y
        assert relative(pred[:, :3], y[:, :3]) < 0.01 and relative(pred[:, 3], y[:, 3]) < 0.01
    # a batch is predicted as its scenes are one by one
    batch = Batch.from_data_list(test)
    assert torch.allclose(rom.predict(batch), torch.cat([rom.predict(d) for d in test]))


def test_where_the_meshes_differ_it_maps_onto_a_reference_mesh_and_says_what_that_loses():
    def mixed(count, seed):
        g = torch.Generator().manual_seed(seed)
        return [block(g, cells=tuple(int(n) for n in torch.randint(8, 13, (3,), generator=g))) for _ in range(count)]
    train, val, test = mixed(12, 0), mixed(4, 1), mixed(4, 2)
    rom = ReducedOrderModel.fit(train, val, SCHEMA, QUANTITIES, **FAST)
    assert rom.layout == {"block": "mapped"}
    assert 0 < rom.floor["block"]["displacement"] < 0.05
    for data in test:
        assert relative(rom.predict(data)[:, :3], data["deformable"].y[:, :3]) < 0.05
    assert "mapped onto a reference mesh" in rom.describe()


def test_a_field_no_mapping_keeps_is_refused_in_one_line_naming_the_solid():
    def rough(count, seed):
        g = torch.Generator().manual_seed(seed)
        return [block(g, cells=tuple(int(n) for n in torch.randint(4, 8, (3,), generator=g)), noise=True)
                for _ in range(count)]
    with pytest.raises(NotApplicable, match="block's meshes differ from run to run.*stress") as refused:
        ReducedOrderModel.fit(rough(6, 0), rough(3, 1), SCHEMA, QUANTITIES, **FAST)
    lost = refused.value.floor["block"]                    # what the round trip lost, which the message quotes
    assert lost["stress"] > 0.05 and f"{lost['stress']:.0%}" in str(refused.value)
    with pytest.raises(NotApplicable, match="at least 2 training runs"):
        ReducedOrderModel.fit(scenes(1, 0), scenes(1, 1), SCHEMA, QUANTITIES, **FAST)
