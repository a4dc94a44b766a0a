"""Every example of README.md runs verbatim, so the README cannot rot.

- Every ``st-opt ...`` line of its ```bash blocks (continuation lines joined), in order, with the
  ``st-opt`` of the running environment, in a temporary folder; except lines that end with a
  ``# needs: <what>`` comment (an external requirement such as a running Dask scheduler).
- Then every ```python block, in order, in one interpreter (a subprocess), in the same folder.
  A failing block is reported with its line in README.md.

The Quick start commands (a new virtual environment, the demo, the test suite) are what CI
runs in a fresh clone (.ci/run); they are not st-opt lines and are not repeated here.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import textwrap
from pathlib import Path

from conftest import ROOT

README = ROOT / "README.md"
ST_OPT = Path(sys.executable).with_name("st-opt")
_FENCE = re.compile(r"^(?P<indent>[ \t]*)```(?P<lang>[\w+-]*)[ \t]*\n(?P<body>.*?)^(?P=indent)```[ \t]*$", re.M | re.S)
_NEEDS = re.compile(r"#\s*needs:\s*\S")

#: What the runner does with the blocks: exec each in one namespace, reporting its README line first.
_RUNNER = """
import json, sys
blocks = json.load(open(sys.argv[1]))
namespace = {"__name__": "__main__"}
for line, path, code in blocks:
    print(f"--- {path}:{line}", flush=True)
    exec(compile("\\n" * (line - 1) + code, path, "exec"), namespace)
"""


def code_blocks(text: str, lang: str) -> list[tuple[int, str]]:
    """``(line of the first code line, dedented code)`` of every fenced block of ``lang``."""
    out = []
    for m in _FENCE.finditer(text):
        if m.group("lang") == lang:
            line = text.count("\n", 0, m.start("body")) + 1
            out.append((line, textwrap.dedent(m.group("body"))))
    return out


def st_opt_lines(text: str) -> list[tuple[int, str]]:
    """The ``st-opt ...`` command lines of the bash blocks (continuations joined), without those marked
    ``# needs: <what>``."""
    out = []
    for first, body in code_blocks(text, "bash"):
        lines = body.splitlines()
        i = 0
        while i < len(lines):
            start, command = first + i, lines[i]
            while command.rstrip().endswith("\\") and i + 1 < len(lines):
                i += 1
                command = command.rstrip()[:-1] + " " + lines[i].strip()
            i += 1
            command = command.strip()
            if command.startswith("st-opt ") and not _NEEDS.search(command):
                out.append((start, command))
    return out


def run_python_blocks(blocks, cwd, path=str(README), timeout=600):
    """Run the blocks in order in one fresh interpreter; the CompletedProcess."""
    spec = Path(cwd) / "blocks.json"
    spec.write_text(json.dumps([(line, path, code) for line, code in blocks]))
    runner = Path(cwd) / "run_blocks.py"
    runner.write_text(_RUNNER)
    env = {**os.environ, "MPLBACKEND": "Agg"}
    return subprocess.run([sys.executable, str(runner), str(spec)], cwd=cwd, capture_output=True, text=True,
                          timeout=timeout, env=env)


def _failed_block(proc) -> str:
    where = [line for line in proc.stdout.splitlines() if line.startswith("--- ")]
    return (where[-1][4:] if where else "?") + "\n" + proc.stderr[-3000:]


def test_the_readme_has_examples():
    text = README.read_text()
    assert len(code_blocks(text, "python")) >= 4
    assert len(st_opt_lines(text)) >= 4


def test_every_readme_example_runs_verbatim(tmp_path):
    """The st-opt lines, then the python blocks, exactly as written in README.md."""
    assert ST_OPT.exists(), f"{ST_OPT}: the st-opt of this environment is missing (pip install the project)"
    text = README.read_text()
    env = {**os.environ, "PATH": f"{ST_OPT.parent}{os.pathsep}{os.environ.get('PATH', '')}", "MPLBACKEND": "Agg"}
    for line, command in st_opt_lines(text):
        proc = subprocess.run(["bash", "-c", command], cwd=tmp_path, capture_output=True, text=True, env=env,
                              timeout=600)
        assert proc.returncode == 0, f"README.md:{line}: {command}\n{proc.stderr[-3000:]}"
    proc = run_python_blocks(code_blocks(text, "python"), tmp_path)
    assert proc.returncode == 0, f"README.md block at {_failed_block(proc)}"


def test_a_failing_example_fails_the_runners(tmp_path):
    """The extraction and the runners catch a broken block and a broken command line, by their line."""
    text = textwrap.dedent("""\
        # Doc

        ```python
        x = 1
        ```

        ```python
        print(undefined_name)
        ```

        ```bash
        st-opt triangulate --calibration nowhere.toml \\
            --keypoints nowhere --skeleton body25b --output o.npz
        st-opt virtual --scheduler tcp://HEAD:8786   # needs: a Dask scheduler
        dask worker tcp://HEAD:8786
        ```
        """)
    blocks = code_blocks(text, "python")
    assert [line for line, _ in blocks] == [4, 8]
    proc = run_python_blocks(blocks, tmp_path, path="doc.md")
    assert proc.returncode != 0 and "NameError" in proc.stderr and _failed_block(proc).startswith("doc.md:8")
    lines = st_opt_lines(text)
    assert [line for line, _ in lines] == [12] and lines[0][1].endswith("--skeleton body25b --output o.npz")
    env = {**os.environ, "PATH": f"{ST_OPT.parent}{os.pathsep}{os.environ.get('PATH', '')}"}
    assert subprocess.run(["bash", "-c", lines[0][1]], cwd=tmp_path, capture_output=True, env=env).returncode != 0
