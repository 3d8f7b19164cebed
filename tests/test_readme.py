r"""The README's quick starts run as a reader would paste them, so that they cannot drift:
each Python block in a fresh interpreter, each shell block in bash, in an empty folder
that holds only what the blocks themselves name (the repository's tiny CalculiX family)."""
import os
import re
import subprocess
import sys

import pytest

ROOT = os.path.join(os.path.dirname(__file__), "..")
BLOCK = re.compile(r"^```(python|bash)\n(.*?)^```", re.M | re.S)


def quickstart_blocks() -> list[tuple[str, str]]:
    with open(os.path.join(ROOT, "README.md")) as f:
        text = f.read()
    start, end = text.index("<!-- quickstarts -->"), text.index("<!-- /quickstarts -->")
    return [(m.group(1), m.group(2)) for m in BLOCK.finditer(text[start:end])]


def test_the_readme_has_three_quick_starts_with_code():
    kinds = [kind for kind, _ in quickstart_blocks()]
    assert kinds.count("python") >= 2 and "bash" in kinds


@pytest.mark.parametrize("number", range(len(quickstart_blocks())))
def test_readme_quick_start_runs(number, tmp_path):
    kind, code = quickstart_blocks()[number]
    os.makedirs(tmp_path / "tests")
    os.symlink(os.path.abspath(os.path.join(ROOT, "tests", "fixtures")), tmp_path / "tests" / "fixtures")
    env = dict(os.environ, PATH=os.path.dirname(sys.executable) + os.pathsep + os.environ.get("PATH", ""),
               MPLBACKEND="Agg")
    command = [sys.executable, "-c", code] if kind == "python" else ["bash", "-euo", "pipefail", "-c", code]
    done = subprocess.run(command, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, f"README block {number} ({kind}) failed:\n{code}\n{done.stdout[-2000:]}" \
                                 f"\n{done.stderr[-3000:]}"
    if kind == "bash":
        # the third quick start ends in ParaView files on the runs' original cells
        written = [f for f in os.listdir(tmp_path / "runs" / "mine" / "vtu")]
        assert any(f.endswith(".vtm") for f in written) and any(f.endswith(".vtu") for f in written)
