"""The README's command blocks: every command parses as written, and every block runs.

Each ``bash`` block of README.md is split into commands (continuation lines joined, comments
dropped). Every ``python -m studyutils`` command must parse with the package's own parser
(:func:`studyutils.cli.build_parser`), its placeholders (``[...]`` options, ``A|B`` choices,
``SURVEY...``) filled with a value of the kind they stand for; ``make`` targets must exist
(``make -n``); scripts and executables must be there.

Then every block runs, one test per block, in a temporary copy of the repository (its files
committed in a git repository of their own, sharing this checkout's ``.venv`` and dataset cache)
with quick parameters, each listed in :func:`_quick`: the quick preset and two training steps
for ``train``, the quick preset and a small grid for ``validate``, the first two frames and the
fast sampler for the sonar files. ``make figures`` (hours) is checked by ``make -n`` and by its
refusal to run on an uncommitted tree, ``make test`` by being the command that runs this file,
``jupyter lab`` by starting it and opening a notebook through its contents API. The inputs the
README names (``line.xtf``, ``survey/``, ``frames.npz``) are the R2Sonic line of the data
registry and two frames written here. After each block the copy's ``figures/`` must be as
committed: no command but ``make figures`` and ``claims`` (which rewrites the claims summary it
regenerates from ``figures/*.json``) writes there.
"""

import hashlib
import os
import re
import secrets
import shlex
import shutil
import socket
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
import requests

from studyutils.cli import build_parser
from studyutils.study import paths

ROOT = paths.ROOT
README = ROOT / "README.md"


def _blocks() -> list[list[str]]:
    """The commands of each of the README's bash blocks, continuation lines joined, comments removed."""
    out = []
    for block in re.findall(r"```bash\n(.*?)```", README.read_text(), re.S):
        joined = re.sub(r"\\\n\s*", " ", block)
        lines = [re.sub(r"\s+#.*$", "", line).strip() for line in joined.splitlines()]
        out.append([line for line in lines if line and not line.startswith("#")])
    return out


BLOCKS = _blocks()
COMMANDS = [c for block in BLOCKS for c in block]
STUDYUTILS = [c for c in COMMANDS if c.startswith(".venv/bin/python -m studyutils ")]

PLACEHOLDERS = [  # (pattern, value): what a placeholder of the README's usage lines stands for
    (r"\[STEM \.\.\.\]", "fig00_dataset"),
    (r"SURVEY\.\.\.", "survey/"),
    (r"CKPT\|none", "data/checkpoints/ur_ours_full.pt"),
    (r"map\.nc\|\.tif\|\.bag", "map.nc"),
    (r"\[--seed K\]", "--seed 1"),
    (r"\[--resolution R\]", "--resolution 0.5"),
]


def _filled(command: str) -> str:
    for pattern, value in PLACEHOLDERS:
        command = re.sub(pattern, value, command)
    return re.sub(r"\[([^\]]*)\]", r"\1", command)  # an optional part, given


def test_the_readme_has_command_blocks():
    assert len(BLOCKS) >= 5 and len(COMMANDS) >= 15 and len(STUDYUTILS) >= 8


@pytest.mark.parametrize("command", STUDYUTILS)
def test_every_studyutils_command_parses(command):
    args = shlex.split(_filled(command))[3:]  # after `.venv/bin/python -m studyutils`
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


# --- every block, run in a temporary copy -------------------------------------------------------------

SONAR_INPUTS = ("line.xtf", "survey/")


def _quick(command: str) -> str:
    """The README's command with quick parameters: the same command on less work."""
    command = _filled(command)
    if " studyutils train " in command:
        command = re.sub(r"--steps \d+", "", command.replace("--preset full", "--preset quick"))
        return command + " --steps 2 --validate-every 0"
    if " studyutils validate " in command:
        return command + " --preset quick --stride 8 --guidance 1 --guidance-steps 2 --steps 1 2"
    if " studyutils map " in command or " studyutils reconstruct " in command:
        if any(f"--input {name}" in command for name in SONAR_INPUTS):
            command += " --max-frames 2"
        if "--method raw" not in command and "--checkpoint none" not in command:
            command = command.replace("--setting study", "") + " --setting fast"
        return command.replace("--points 20000", "--points 2000").replace("--samples 4", "--samples 2")
    return command


def _write_frames(path: Path) -> None:
    """Two frames in the README's npz layout: a gently sloping seabed about 50 m below the sensor."""
    rng = np.random.default_rng(0)
    points, frame, poses = [], [], []
    for f in range(2):
        xy = rng.uniform([-20, -60], [20, 60], size=(1500, 2))
        z = 50.0 + 0.05 * xy[:, 1] + 0.3 * np.sin(xy[:, 0] / 5.0)
        points.append(np.column_stack([xy, z]))
        frame.append(np.full(len(xy), f))
        pose = np.eye(4)
        pose[0, 3] = 10.0 * f
        poses.append(pose)
    np.savez(path, points=np.concatenate(points), frame=np.concatenate(frame), poses=np.stack(poses))


def _snapshot(folder: Path) -> dict[str, str]:
    return {p.relative_to(folder).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def copy(tmp_path_factory) -> Path:
    """A copy of the repository's files (tracked and not ignored), committed in a repository of its
    own, with this checkout's ``.venv``; the README's inputs beside it."""
    from studyutils.io import registry

    dest = tmp_path_factory.mktemp("readme") / "repo"
    listed = subprocess.run(["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"], cwd=ROOT,
                            capture_output=True, text=True, check=True).stdout.split("\0")
    for name in listed:
        if name and (ROOT / name).is_file():
            (dest / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / name, dest / name)
    (dest / ".venv").symlink_to(ROOT / ".venv")
    for args in (["init", "-q"], ["add", "-A"], ["-c", "user.name=test", "-c", "user.email=test@localhost",
                                                  "commit", "-q", "-m", "copy"]):
        subprocess.run(["git", *args], cwd=dest, check=True, capture_output=True)
    try:
        xtf = registry.fetch("r2sonic_xtf")
    except registry.DataError as err:
        pytest.skip(f"real data file not available: {err}")
    (dest / "line.xtf").symlink_to(xtf)
    (dest / "survey").mkdir()
    (dest / "survey" / xtf.name).symlink_to(xtf)
    _write_frames(dest / "frames.npz")
    return dest


def _env(copy: Path) -> dict:
    """This process's environment for the copy: its package first, the shared dataset cache, and no
    figures folder set (the defaults are under test)."""
    env = {k: v for k, v in os.environ.items() if k != paths.ENV_FIGURES_DIR}
    env.update(PYTHONPATH=str(copy), STUDYUTILS_CACHE_DIR=str(paths.cache_dir()), MPLBACKEND="Agg")
    return env


def _run(command: str, copy: Path, env: dict, timeout: int = 900) -> subprocess.CompletedProcess:
    return subprocess.run(["bash", "-c", command], cwd=copy, env=env, capture_output=True, text=True,
                          timeout=timeout)


def _block(first_word: str) -> list[str]:
    return next(b for b in BLOCKS if any(first_word in c for c in b))


def test_the_copy_imports_its_own_package(copy):
    done = _run(".venv/bin/python -c 'import studyutils; print(studyutils.__file__)'", copy, _env(copy))
    assert done.returncode == 0 and done.stdout.strip().startswith(str(copy)), done.stdout + done.stderr


@pytest.mark.notebook
def test_the_make_block(copy):
    block = _block("make figures")
    assert all(c.split()[0] == "make" for c in block)
    env, before = _env(copy), _snapshot(copy / "figures")
    for command in block:
        done = _run(command.replace("make ", "make -n ", 1), copy, env)
        assert done.returncode == 0, f"{command}: {done.stderr[-2000:]}"
    (copy / "uncommitted.txt").write_text("a change\n")
    try:
        done = _run("make figures", copy, env)
    finally:
        (copy / "uncommitted.txt").unlink()
    assert done.returncode == 2 and "uncommitted changes" in done.stdout + done.stderr
    assert _snapshot(copy / "figures") == before


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.notebook
def test_the_jupyterlab_block(copy):
    """The exports, then JupyterLab on notebooks/ (with --allow-root as root, as the README says):
    its contents API opens a py:percent notebook as a notebook."""
    block = _block("jupyter lab")
    exports = [c for c in block if c.startswith("export ")]
    lab = next(c for c in block if "jupyter lab" in c)
    exports = [c.replace("/abs/path/to/mirror", os.environ.get(paths.ENV_DATA_MIRROR, "")) for c in exports]
    port, token = _free_port(), secrets.token_hex(8)
    extra = f" --no-browser --port={port} --IdentityProvider.token={token}" + (" --allow-root" if os.getuid() == 0 else "")
    log = copy / "build" / "jupyterlab.log"
    log.parent.mkdir(exist_ok=True)
    with open(log, "w") as out:
        server = subprocess.Popen(["bash", "-c", "; ".join(exports + ["exec " + lab + extra])], cwd=copy,
                                  env=_env(copy), stdout=out, stderr=subprocess.STDOUT)
    try:
        url = f"http://127.0.0.1:{port}/api/contents/fig00_dataset.py?type=notebook&content=1"
        deadline, reply = time.monotonic() + 120, None
        while time.monotonic() < deadline and server.poll() is None:
            try:
                reply = requests.get(url, headers={"Authorization": f"token {token}"}, timeout=10)
                break
            except requests.ConnectionError:
                time.sleep(1)
        assert reply is not None, f"JupyterLab did not answer: {log.read_text()[-2000:]}"
        assert reply.status_code == 200, reply.text[:500]
        nb = reply.json()
        assert nb["type"] == "notebook" and len(nb["content"]["cells"]) > 5
        home = requests.get(f"http://127.0.0.1:{port}/lab", headers={"Authorization": f"token {token}"}, timeout=10)
        assert home.status_code == 200 and "JupyterLab" in home.text
    finally:
        server.terminate()
        server.wait(timeout=30)


def _run_block(copy: Path, block: list[str]) -> list[str]:
    """Run each command of ``block`` with quick parameters; the figures folder must not change."""
    env, before, ran = _env(copy), _snapshot(copy / "figures"), []
    for command in block:
        command, start = _quick(command), time.monotonic()
        done = _run(command, copy, env)
        print(f"{time.monotonic() - start:6.1f} s  {command}")
        assert done.returncode == 0, f"{command}: {(done.stdout + done.stderr)[-3000:]}"
        after = _snapshot(copy / "figures")
        if " studyutils claims" in command:  # it regenerates the claims summary from figures/*.json
            changed = {k for k in after.keys() | before.keys() if after.get(k) != before.get(k)}
            assert changed <= {f"claims_summary.{ext}" for ext in ("md", "json", "png")}, changed
        else:
            assert after == before, f"{command} changed figures/"
        before = after
        ran.append(command)
    return ran


@pytest.mark.notebook
def test_the_papermill_block(copy):
    _run_block(copy, _block("papermill"))
    assert (copy / "build" / "fig00_dataset.ipynb").is_file()
    assert (copy / "build" / "figures" / "fig00_dataset.json").is_file()


@pytest.mark.notebook
@pytest.mark.slow
def test_the_own_survey_block(copy):
    _run_block(copy, _block("--method raw"))
    for name in ("line_raw.nc", "line.tif", "line.laz", "survey.bag", "line_dense.laz"):
        assert (copy / name).is_file(), name


@pytest.mark.notebook
@pytest.mark.slow
def test_the_reference_block(copy):
    ran = _run_block(copy, _block(" studyutils validate "))
    assert any(" train " in c for c in ran) and (copy / "dense.npz").is_file() and (copy / "map.nc").is_file()
    assert (copy / "build" / "site" / "index.html").is_file()
