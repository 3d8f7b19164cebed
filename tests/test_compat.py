import pytest
import torch

from reference import case_batch, case_scenes, load_cases
from helpers import DEVICES, permute_scene
from torch_unisoma.compat import load_reference_state_dict, schema_from_reference_kwargs, unisoma_from_reference_kwargs
from torch_unisoma.data import SceneSchema
from torch_geometric.data import Batch

CASES = load_cases()


def reference_model(case, device="cpu", fast=True, **options):
    model = unisoma_from_reference_kwargs(case["reference_kwargs"], fast=fast, **options)
    return load_reference_state_dict(model, case["state_dict"]).to(device).eval()


def relative_error(a, b):
    return float((a - b).norm() / b.norm())


@pytest.mark.parametrize("fast", [True, False], ids=["fast", "readable"])
@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("name", sorted(CASES))
def test_reproduces_authors_output(name, device, fast):
    case = CASES[name]
    model = reference_model(case, device, fast)
    batch = case_batch(case).to(device)
    with torch.no_grad():
        out = model(batch)
    assert relative_error(out, batch["deformable"].y) <= 1e-5


@pytest.mark.parametrize("fast", [True, False], ids=["fast", "readable"])
@pytest.mark.parametrize("name", sorted(CASES))
def test_reproduces_authors_output_in_the_low_memory_form(name, fast):
    # blocks of 7 points: every scene's points and edges split across blocks
    case = CASES[name]
    model = reference_model(case, fast=fast, memory="low", block_points=7)
    batch = case_batch(case)
    with torch.no_grad():
        out = model(batch)
    assert relative_error(out, batch["deformable"].y) <= 1e-5


@pytest.mark.parametrize("name", sorted(CASES))
def test_reproduces_authors_output_with_shuffled_points(name):
    # The contract lets an object's points interleave with other objects' points.
    case = CASES[name]
    model = reference_model(case)
    g = torch.Generator().manual_seed(1)
    scenes = [permute_scene(s, g)[0] for s in case_scenes(case)]
    batch = Batch.from_data_list(scenes)
    with torch.no_grad():
        out = model(batch)
    assert relative_error(out, batch["deformable"].y) <= 1e-5


def test_reproduces_authors_output_in_float64():
    case = CASES["bilateral"]
    model = reference_model(case).double()
    batch = case_batch(case)
    for store in batch.stores:
        for key, value in store.items():
            if torch.is_tensor(value) and value.is_floating_point():
                store[key] = value.double()
    with torch.no_grad():
        out = model(batch)
    assert out.dtype == torch.float64
    assert relative_error(out, batch["deformable"].y) <= 1e-5


def test_unknown_reference_weight_is_named():
    case = CASES["plate"]
    model = unisoma_from_reference_kwargs(case["reference_kwargs"])
    state = dict(case["state_dict"])
    state["processors.0.mystery.weight"] = torch.zeros(3)
    with pytest.raises(ValueError, match="mystery"):
        load_reference_state_dict(model, state)


def test_missing_reference_weight_is_named():
    case = CASES["plate"]
    model = unisoma_from_reference_kwargs(case["reference_kwargs"])
    state = {k: v for k, v in case["state_dict"].items() if not k.startswith("deformable_ffn_out")}
    with pytest.raises(ValueError, match="decoders.0.head"):
        load_reference_state_dict(model, state)


def test_reference_weights_of_another_size_are_refused():
    case = CASES["plate"]
    kwargs = dict(case["reference_kwargs"], emb_dim=32)
    with pytest.raises(ValueError, match="same sizes"):
        load_reference_state_dict(unisoma_from_reference_kwargs(kwargs), case["state_dict"])


PAPER = dict(emb_dim=128, slice_num=32, use_edge=True, load_dim=6, rigid_dim=3, input_deformable_dim=3,
             processor_num=2, attention_heads_num=8, mlp_ratio=4)


@pytest.mark.parametrize(
    "scene, extra, expected",
    [
        ("deforming plate", dict(output_deformable_dim=4, load_num=1, rigid_num=1, deformable_num=1,
                                 contact_id=[[0, 1]]), 880_900),
        ("cavity grasping", dict(output_deformable_dim=3, load_num=2, rigid_num=2, deformable_num=1,
                                 contact_id=[[0, 1], [0, 2]]), 1_420_291),
        ("bilateral stamping", dict(output_deformable_dim=5, load_num=2, rigid_num=2, deformable_num=2,
                                    contact_id=[[0, 1], [0, 2], [0, 3], [1, 2], [1, 3]]), 2_824_458),
        ("unilateral stamping", dict(output_deformable_dim=5, load_num=16, rigid_num=17, deformable_num=2,
                                     contact_id=[[0, i] for i in range(1, 19)]), 5_667_274),
        ("cavity extruding", dict(output_deformable_dim=3, load_num=4, rigid_num=4, deformable_num=3,
                                  contact_id=[[0, 1], [1, 2], [0, 3], [0, 4], [0, 5], [0, 6]]), 4_108_809),
    ],
)
def test_parameter_counts_match_the_paper(scene, extra, expected):
    model = unisoma_from_reference_kwargs({**PAPER, **extra})
    assert sum(p.numel() for p in model.parameters()) == expected


def renamed(schema, prefix):
    name = {s: f"{prefix}{i}" for i, s in enumerate(list(schema.deformable) + list(schema.rigid))}
    return SceneSchema(deformable=[name[s] for s in schema.deformable], rigid=[name[s] for s in schema.rigid],
                       loads=[name[s] for s in schema.loads], contacts=[(name[a], name[b]) for a, b in schema.contacts])


@pytest.mark.parametrize("name", sorted(CASES))
def test_a_schema_with_ones_own_names_computes_the_same_function(name):
    case = CASES[name]
    schema = renamed(schema_from_reference_kwargs(case["reference_kwargs"]), "part_")
    model = unisoma_from_reference_kwargs(case["reference_kwargs"], schema=schema)
    assert model.schema == schema
    load_reference_state_dict(model, case["state_dict"]).eval()
    batch = case_batch(case)
    with torch.no_grad():
        torch.testing.assert_close(model(batch), reference_model(case)(batch), rtol=0, atol=0)


def test_a_schema_of_another_structure_is_refused():
    kwargs = CASES["plate"]["reference_kwargs"]
    generated = schema_from_reference_kwargs(kwargs)
    extra = SceneSchema(deformable=list(generated.deformable), rigid=list(generated.rigid) + ["spare"],
                        loads=list(generated.loads), contacts=list(generated.contacts))
    with pytest.raises(ValueError, match="does not have the reference's structure"):
        unisoma_from_reference_kwargs(kwargs, schema=extra)
