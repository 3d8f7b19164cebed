r"""Helpers for the tests of bad own runs: a small folder of good runs, a run
configuration beside it, and a check that a command either works or fails in one
``error:`` line."""
from __future__ import annotations

import json
import math
import sys

from cae_runs import write_runs
from torch_unisoma.cli import main

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib


def config(tmp_path, manifest: str, **extra) -> str:
    r"""A run configuration for ``manifest``: a tiny Unisoma, one epoch, no progress bars."""
    lines = [f'out = "{tmp_path / "run"}"', "[data]", 'source = "files"', f'manifest = "{manifest}"']
    lines += [f"{k} = {json.dumps(v)}" for k, v in extra.items()]
    lines += ["[model]", 'name = "unisoma"', "hidden_channels = 8", "num_slices = 2", "heads = 2", "[train]",
              "epochs = 1", "batch_size = 2", "progress = false"]
    path = tmp_path / "run.toml"
    path.write_text("\n".join(lines) + "\n")
    return str(path)


def good_runs(root, count: int = 4, frames: int = 3) -> str:
    return write_runs(str(root), count, frames)


def read_toml(path: str) -> dict:
    with open(path, "rb") as f:
        return tomllib.load(f)


def _value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float) and not math.isfinite(v):
        return "nan" if v != v else ("inf" if v > 0 else "-inf")
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(k)} = {_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(v)


def write_toml(path: str, tables: dict) -> None:
    r"""A manifest as TOML: top-level values, tables, and tables of tables (``[solids.plate]``)."""
    out = [f"{k} = {_value(v)}" for k, v in tables.items() if not isinstance(v, dict)]
    for name, table in tables.items():
        if not isinstance(table, dict):
            continue
        plain = {k: v for k, v in table.items() if not isinstance(v, dict)}
        nested = {k: v for k, v in table.items() if isinstance(v, dict)}
        out.append(f"[{name}]")
        out += [f"{k} = {_value(v)}" for k, v in plain.items()]
        for sub, values in nested.items():
            out.append(f"[{name}.{json.dumps(sub)}]")
            out += [f"{k} = {_value(v)}" for k, v in values.items()]
    with open(path, "w") as f:
        f.write("\n".join(out) + "\n")


def outcome(capsys, command: list[str]) -> tuple[int, list[str]]:
    r"""Runs ``command`` through the CLI; returns its exit status and its stderr lines."""
    capsys.readouterr()
    status = main(command)
    return status, [line for line in capsys.readouterr().err.splitlines() if line.strip()]


def assert_one_error_line(capsys, command: list[str], *names: str) -> str:
    r"""``command`` exits 2 with exactly one ``error:`` line, which names each of ``names``."""
    status, err = outcome(capsys, command)
    assert status == 2, f"exit {status}, stderr {err}"
    assert len(err) == 1 and err[0].startswith("error: "), err
    for name in names:
        assert name in err[0], f"{name!r} not in {err[0]!r}"
    return err[0]


def assert_works_or_one_error_line(capsys, command: list[str], out) -> tuple[int, list[str]]:
    r"""Exit 0 with finite results in ``out``, or exit 2 with exactly one ``error:`` line."""
    status, err = outcome(capsys, command)
    assert not any("Traceback" in line for line in err), err
    if status == 0:
        result = json.loads((out / "result.json").read_text())
        values = [v for solid in result["metrics"].values() for v in solid.values()]
        assert values and all(math.isfinite(v) for v in values), result["metrics"]
    else:
        assert status == 2, f"exit {status}, stderr {err}"
        assert len(err) == 1 and err[0].startswith("error: "), err
    return status, err
