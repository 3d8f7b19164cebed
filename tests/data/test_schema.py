import pytest

from torch_unisoma import SceneSchema
from helpers import STAMP


def test_counts_and_indices():
    assert STAMP.solids == ("metal", "rubber", "die1", "die2")
    assert STAMP.contact_indices == ((0, 1), (0, 2), (0, 3), (1, 2), (1, 3))
    assert (STAMP.num_deformable, STAMP.num_rigid, STAMP.num_loads, STAMP.num_contacts) == (2, 2, 2, 5)


def test_round_trip_through_a_plain_dict():
    d = STAMP.to_dict()
    assert all(isinstance(v, list) for v in d.values())
    assert SceneSchema.from_dict(d) == STAMP


def test_rigid_in_contact():
    schema = SceneSchema(deformable=["a"], rigid=["t", "idle"], loads=["t"], contacts=[("t", "a")])
    assert schema.rigid_in_contact == (0,)


@pytest.mark.parametrize(
    "kwargs, culprit",
    [
        (dict(deformable=[]), "at least one deformable"),
        (dict(deformable=["a", "a"]), "'a' appears twice"),
        (dict(deformable=["a"], rigid=["a"]), "'a' appears twice"),
        (dict(deformable=["a"], rigid=["t"], loads=["ghost"]), r"loads\[0\].*'ghost'"),
        (dict(deformable=["a"], rigid=["t"], contacts=[("a", "ghost")]), r"contacts\[0\].*'ghost'"),
        (dict(deformable=["a"], rigid=["t"], contacts=[("t", "t")]), "'t' cannot be in contact with itself"),
        (dict(deformable=["a"], rigid=["t"], contacts=[("a", "t"), ("t", "a")]), r"contacts\[1\].*twice"),
        (dict(deformable=["a"], contacts=[("a",)]), "pair of names"),
        (dict(deformable="plate"), "list of names"),
        (dict(deformable=[""]), "non-empty string"),
    ],
)
def test_bad_schema_names_the_culprit(kwargs, culprit):
    with pytest.raises(ValueError, match=culprit):
        SceneSchema(**kwargs)


def test_from_dict_names_unknown_keys():
    with pytest.raises(ValueError, match="solids"):
        SceneSchema.from_dict({"deformable": ["a"], "solids": []})
