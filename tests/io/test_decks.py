r"""A deck's materials: the constants each solid is made of, by its section."""
import pytest

from torch_unisoma.io.decks import read_materials, solid_material

DECK = """*HEADING
two solids
*NODE
1, 0., 0., 0.
*MATERIAL, NAME=Steel
*ELASTIC
210000.0, 0.3
*PLASTIC
250.0, 0.
400.0, 0.1
** a comment inside the block
*DENSITY
7.85e-9
*MATERIAL, NAME=RUBBER
*ELASTIC
5.0, 0.45
*SOLID SECTION, ELSET=PLATE, MATERIAL=STEEL
*SOLID SECTION, ELSET=PAD, MATERIAL=Rubber
*STEP
*STATIC
*PLASTIC
1., 2.
*END STEP
"""


def test_each_material_gives_its_modulus_yield_and_hardening_and_each_section_its_material(tmp_path):
    path = tmp_path / "job.inp"
    path.write_text(DECK)
    materials, sections = read_materials(str(path))
    assert materials == {"STEEL": {"young": 210000.0, "poisson": 0.3, "yield": 250.0, "hardening": 1500.0},
                         "RUBBER": {"young": 5.0, "poisson": 0.45}}     # a *PLASTIC outside a material is not its
    assert sections == {"PLATE": "STEEL", "PAD": "RUBBER"}
    assert solid_material(str(path), "plate")["yield"] == 250.0          # by the solid's name
    assert solid_material(str(path), "insert", block="PAD")["young"] == 5.0
    with pytest.raises(ValueError, match="no one section for element set.*'insert'"):
        solid_material(str(path), "insert")
    path.write_text(DECK.replace("210000.0, 0.3", ""))
    with pytest.raises(ValueError, match=r"line 6: \*ELASTIC needs numbers"):
        read_materials(str(path))
