"""The README's command blocks: every command parses as written, and the cheap ones run.

Each ``bash`` block of README.md is split into commands (continuation lines joined, comments
dropped). Every ``python -m studyutils`` command must parse with the package's own parser
(:func:`studyutils.cli.build_parser`), its placeholders (``[...]`` options, ``A|B`` choices,
``SURVEY...``) filled with a value of the kind they stand for; ``make`` targets must exist
(``make -n``); scripts and executables must be there. The commands that take seconds run for
real on quick inputs, their outputs in a temporary folder: the papermill pipe and the package's
notebook runner on ``fig00_dataset`` in quick mode, and the raw map of the R2Sonic line.
"""

import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from studyutils.cli import build_parser
from studyutils.study import paths

ROOT = paths.ROOT
README = ROOT / "README.md"


def _commands() -> list[str]:
    """Every command of the README's bash blocks, continuation lines joined, comments removed."""
    out = []
    for block in re.findall(r"```bash\n(.*?)```", README.read_text(), re.S):
        joined = re.sub(r"\\\n\s*", " ", block)
        for line in joined.splitlines():
            line = re.sub(r"\s+#.*$", "", line).strip()
            if line and not line.startswith("#"):
                out.append(line)
    return out


COMMANDS = _commands()
STUDYUTILS = [c for c in COMMANDS if c.startswith(".venv/bin/python -m studyutils ")]

PLACEHOLDERS = [  # (pattern, value): what a placeholder of the README's usage lines stands for
    (r"\[STEM \.\.\.\]", "fig00_dataset"),
    (r"SURVEY\.\.\.", "survey/"),
    (r"CKPT\|none", "none"),
    (r"map\.nc\|\.tif\|\.bag", "map.nc"),
    (r"\[--seed K\]", "--seed 1"),
    (r"\[--resolution R\]", "--resolution 0.5"),
]


def _filled(command: str) -> list[str]:
    for pattern, value in PLACEHOLDERS:
        command = re.sub(pattern, value, command)
    command = re.sub(r"\[([^\]]*)\]", r"\1", command)  # an optional part, given
    return shlex.split(command)[3:]  # after `.venv/bin/python -m studyutils`


def test_the_readme_has_command_blocks():
    assert len(COMMANDS) >= 15 and len(STUDYUTILS) >= 8


@pytest.mark.parametrize("command", STUDYUTILS)
def test_every_studyutils_command_parses(command):
    args = _filled(command)
    try:
        build_parser().parse_args(args)
    except SystemExit as err:  # argparse's way of refusing
        pytest.fail(f"the README's command does not parse ({err.code}): {' '.join(args)}")


def test_every_make_target_script_and_executable_exists():
    for command in COMMANDS:
        first = command.split()[0]
        if first == "make":
            target = command.split()[1]
            done = subprocess.run(["make", "-n", target], cwd=ROOT, capture_output=True, text=True)
            assert done.returncode == 0, f"make {target}: {done.stderr}"
        elif first.startswith("scripts/"):
            script = ROOT / first
            assert script.is_file() and os.access(script, os.X_OK), f"{first} is not an executable script"
            assert subprocess.run(["bash", "-n", str(script)]).returncode == 0
        elif first.startswith(".venv/bin/"):
            assert (ROOT / first).is_file(), f"{first} is not installed"
        elif first != "export":
            pytest.fail(f"a README command of unknown kind: {command}")


def _env(tmp_path: Path) -> dict:
    return {**os.environ, "STUDYUTILS_FIGURES_DIR": str(tmp_path / "figures"), "MPLBACKEND": "Agg"}


@pytest.mark.notebook
def test_the_papermill_pipe_runs_as_written(tmp_path):
    pipe = next(c for c in COMMANDS if "papermill" in c)
    pipe = pipe.replace("build/fig00_dataset.ipynb", str(tmp_path / "fig00_dataset.ipynb"))
    done = subprocess.run(pipe, shell=True, cwd=ROOT, env=_env(tmp_path), capture_output=True, text=True,
                          timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    assert (tmp_path / "fig00_dataset.ipynb").is_file() and (tmp_path / "figures" / "fig00_dataset.json").is_file()


@pytest.mark.notebook
def test_the_notebook_runner_and_the_raw_map_run_as_written(tmp_path):
    from studyutils.io import registry

    runner = next(c for c in STUDYUTILS if " notebooks fig00_dataset " in c)
    raw = next(c for c in STUDYUTILS if "--method raw" in c)
    try:
        xtf = registry.fetch("r2sonic_xtf")
    except registry.DataError as err:
        pytest.skip(f"real data file not available: {err}")
    for command in (runner, raw.replace("line.xtf", str(xtf)).replace("line_raw.nc", str(tmp_path / "line_raw.nc"))):
        args = shlex.split(command)[1:]
        done = subprocess.run([sys.executable, *args], cwd=ROOT, env=_env(tmp_path), capture_output=True,
                              text=True, timeout=600)
        assert done.returncode == 0, f"{command}: {done.stderr[-2000:]}"
    assert (tmp_path / "line_raw.nc").is_file()
