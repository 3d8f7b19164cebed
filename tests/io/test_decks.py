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


def test_a_material_in_an_included_file_is_read_in_place_and_a_missing_or_circular_include_is_named(tmp_path):
    (tmp_path / "lib").mkdir()
    (tmp_path / "lib" / "metals.inp").write_text("*MATERIAL, NAME=AL\n*ELASTIC\n70000., 0.33\n"
                                                 "*PLASTIC\n120., 0.\n")
    (tmp_path / "job.inp").write_text('*HEADING\n*INCLUDE, INPUT="lib/metals.inp"\n'
                                      "*SOLID SECTION, ELSET=BLOCK, MATERIAL=AL\n*STEP\n*END STEP\n")
    materials, sections = read_materials(str(tmp_path / "job.inp"))
    assert materials == {"AL": {"young": 70000.0, "poisson": 0.33, "yield": 120.0, "hardening": 0.0}}
    assert sections == {"BLOCK": "AL"}
    (tmp_path / "lib" / "metals.inp").write_text("*MATERIAL, NAME=AL\n*ELASTIC\n\n*STEP\n")
    with pytest.raises(ValueError, match=r"metals.inp', line 2: \*ELASTIC needs numbers"):
        read_materials(str(tmp_path / "job.inp"))                    # the line of the file that holds it
    (tmp_path / "job.inp").write_text("*INCLUDE, INPUT=missing.inp\n")
    with pytest.raises(FileNotFoundError, match="line 1: \\*INCLUDE names 'missing.inp'"):
        read_materials(str(tmp_path / "job.inp"))
    (tmp_path / "job.inp").write_text("*INCLUDE, INPUT=job.inp\n")
    with pytest.raises(ValueError, match="includes itself"):
        read_materials(str(tmp_path / "job.inp"))
