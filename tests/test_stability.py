r"""The stability suite (torch_unisoma.stability): every case, every model, outcome ok."""
import pytest

from torch_unisoma import ops
from torch_unisoma.stability import CASES, run_case

PARAMS = [(case, model) for case in CASES for model in case.models]


@pytest.mark.parametrize("case, model", PARAMS, ids=[f"{c.name}-{m}" for c, m in PARAMS])
def test_case(case, model):
    if case.check == "forward" and model != "unisoma":
        pytest.skip("200k points through a 15-layer graph network is a benchmark, not a unit test "
                    "(python -m torch_unisoma check runs it)")
    if case.check == "low_memory_step" and not ops._cluster_ext():
        pytest.skip("kNN edges of a million points need torch-cluster (the pure-torch kNN is quadratic)")
    row = run_case(case, model)
    assert row["outcome"] == "ok", row
