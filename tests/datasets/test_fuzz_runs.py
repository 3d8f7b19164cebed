r"""Seeded fuzzing of a good folder of runs: manifest values and files mutated at random,
then ``train`` on it. Every outcome must be exit 0 with finite results, or exit 2 with
exactly one ``error:`` line and no traceback. A few cases run by default; the slow tier
(``pytest --slow``, ``make test-slow``) runs a few hundred."""
import os
import random
import shutil

import meshio
import numpy as np
import pytest

from bad_runs import assert_works_or_one_error_line, config, good_runs, read_toml, write_toml

KEYS = [("runs", "folders"), ("runs", "eval"), ("runs", "test"), ("runs", "seed"), ("runs", "length_scale"),
        ("samples", "task"), ("samples", "input_frame"), ("samples", "target_frame"),
        ("schema", "deformable"), ("schema", "rigid"), ("schema", "loads"), ("schema", "contacts"),
        ("solids.plate", "file"), ("solids.plate", "displacement"), ("solids.plate", "targets"),
        ("solids.plate", "inputs"), ("solids.plate", "block"), ("solids.plate", "instance"),
        ("tools.punch", "file"), ("tools.punch", "points"), ("tools.punch", "translation"),
        ("tools.punch", "transform"), ("tools.punch", "displacement"), ("tools.punch", "seed")]
VALUES = [0, 1, 2, 3, 7, -1, 0.5, 1.5, 0.0, 1e300, float("nan"), True, False, "", "x", "S", "U", "last",
          "max_load", "run_*", "run_00[01]", "punch.csv", "punch.stl", "plate_{frame:03d}.vtu", "plate_000.vtu",
          [], ["S"], ["U"], ["S", "S"], ["run_000"], ["run_003", "run_002"], [1, 2], [[0.0, 0.0, 1.0]],
          [["plate", "punch"]], ["plate"], ["punch"], {"a": 1}, 0.25]


def _mutate_manifest(rng: random.Random, tables: dict) -> str:
    section, key = rng.choice(KEYS)
    node = tables
    for part in section.split("."):
        node = node.setdefault(part, {})
    action = rng.random()
    if action < 0.1:
        node.pop(key, None)
        return f"drop {section}.{key}"
    if action < 0.15:
        node[key + "x"] = 1
        return f"unknown {section}.{key}x"
    node[key] = rng.choice(VALUES)
    return f"{section}.{key} = {node[key]!r}"


def _files(root) -> list[str]:
    return sorted(os.path.join(d, f) for d, _, fs in os.walk(root) for f in fs
                  if f != "runs.toml" and "processed" not in d)


def _mutate_file(rng: random.Random, root) -> str:
    runs = sorted(p for p in os.listdir(root) if p.startswith("run_"))
    run = os.path.join(root, rng.choice(runs))
    path = rng.choice(_files(run))
    kind = rng.choice(["truncate", "delete", "garbage", "empty", "nan_points", "nan_field", "width", "csv_text",
                       "csv_nan", "csv_rows", "csv_zero", "broken_link", "renumber", "other_mesh", "empty_run"])
    if kind == "truncate":
        data = open(path, "rb").read()
        open(path, "wb").write(data[:int(len(data) * rng.uniform(0.05, 0.95))])
    elif kind == "delete":
        os.remove(path)
    elif kind == "garbage":
        open(path, "wb").write(bytes(rng.randrange(256) for _ in range(rng.randrange(1, 400))))
    elif kind == "empty":
        open(path, "wb").close()
    elif kind in ("nan_points", "nan_field", "width", "other_mesh") and path.endswith(".vtu"):
        try:
            mesh = meshio.read(path)
        except (SystemExit, Exception):          # an earlier mutation broke it already
            return f"{kind} {os.path.relpath(path, root)} (unreadable already)"
        if kind == "nan_points":
            mesh.points[rng.randrange(len(mesh.points))] = rng.choice([np.nan, np.inf])
        elif kind == "nan_field":
            mesh.point_data["U"][rng.randrange(len(mesh.points))] = np.nan
        elif kind == "width":
            mesh.cell_data["S"] = [np.tile(mesh.cell_data["S"][0].reshape(-1, 1), (1, rng.choice([2, 6])))]
        else:
            mesh = meshio.Mesh(mesh.points[:-4], [("tetra", np.array([[0, 1, 2, 3]]))],
                               point_data={"U": mesh.point_data["U"][:-4]}, cell_data={"S": [np.ones(1)]})
        meshio.write(path, mesh)
    elif kind.startswith("csv"):
        csv = os.path.join(run, "punch.csv")
        try:
            rows = np.loadtxt(csv, delimiter=",", ndmin=2)
        except (OSError, ValueError):
            rows = np.zeros((3, 3))
        if kind == "csv_text":
            open(csv, "a").write("a,b,c\n")
        elif kind == "csv_nan":
            rows[rng.randrange(len(rows))] = np.nan
            np.savetxt(csv, rows, delimiter=",")
        elif kind == "csv_rows":
            np.savetxt(csv, rows[:rng.randrange(1, len(rows))] if rng.random() < 0.5 else rows[:, :2], delimiter=",")
        else:
            np.savetxt(csv, np.zeros_like(rows), delimiter=",")
    elif kind == "broken_link":
        shutil.rmtree(run)
        os.symlink(os.path.join(root, "nowhere"), run)
    elif kind == "renumber" and path.endswith(".vtu"):
        os.rename(path, os.path.join(run, f"plate_{rng.choice([5, 9, 11]):03d}.vtu"))
    elif kind == "empty_run":
        shutil.rmtree(run)
        os.makedirs(run)
    return f"{kind} {os.path.relpath(path, root)}"


def fuzz_case(tmp_path, template, capsys, seed: int) -> None:
    rng = random.Random(seed)
    root = tmp_path / f"case_{seed}"
    shutil.copytree(template, root, symlinks=True)
    manifest = str(root / "runs.toml")
    done = []
    for _ in range(rng.choice([1, 1, 2])):
        if rng.random() < 0.5:
            tables = read_toml(manifest)
            done.append(_mutate_manifest(rng, tables))
            write_toml(manifest, tables)
        else:
            done.append(_mutate_file(rng, root))
    work = tmp_path / f"work_{seed}"
    work.mkdir()
    command = ["train", "--config", config(work, manifest, task=rng.choice(["longtime", "rollout"]))]
    try:
        assert_works_or_one_error_line(capsys, command, work / "run")
    except AssertionError as error:
        raise AssertionError(f"seed {seed}, mutations {done}: {error}") from None
    shutil.rmtree(root, ignore_errors=True)
    shutil.rmtree(work, ignore_errors=True)


@pytest.fixture(scope="module")
def template(tmp_path_factory):
    root = tmp_path_factory.mktemp("good")
    good_runs(root)
    return root


@pytest.mark.parametrize("seed", range(12))
def test_fuzzed_runs_work_or_fail_in_one_line(tmp_path, template, capsys, seed):
    fuzz_case(tmp_path, template, capsys, seed)


@pytest.mark.slow
@pytest.mark.parametrize("block", range(10))
def test_fuzzed_runs_work_or_fail_in_one_line_many(tmp_path, template, capsys, block):
    for seed in range(1000 + 30 * block, 1030 + 30 * block):      # 300 cases in all
        fuzz_case(tmp_path, template, capsys, seed)
