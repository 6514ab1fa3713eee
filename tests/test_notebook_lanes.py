"""The parallel notebook runner (`python -m studyutils notebooks --jobs 2`): its order and its lanes.

The lanes are tested with stand-in commands (a notebook run takes minutes); the notebooks
themselves run in tests/test_notebooks.py.
"""

import sys

import pytest

from studyutils.study import notebooks

STEMS = [p.stem for p in notebooks.notebook_paths()]


def test_every_notebook_has_a_cost_hint_and_the_tables_name_real_notebooks():
    assert set(notebooks.COST_HINT_S) == set(STEMS)
    named = set(notebooks.AFTER) | {d for deps in notebooks.AFTER.values() for d in deps} | set(notebooks.ALONE)
    assert named <= set(STEMS)


def test_one_lane_keeps_the_name_order():
    assert notebooks.schedule(STEMS, 1) == [[s] for s in STEMS]


def test_two_lanes_respect_after_and_alone_and_start_the_longest_first():
    waves = notebooks.schedule(STEMS, 2)
    order = [s for wave in waves for s in wave]
    assert sorted(order) == sorted(STEMS)
    assert waves[0] == ["temporal_context", "tab1_reconstruction"]  # the two longest, no AFTER
    for stem, deps in notebooks.AFTER.items():
        for d in deps:
            assert order.index(d) < order.index(stem), (d, stem)
    # the timing notebooks start last, each in a wave of its own
    assert order[-len(notebooks.ALONE):] == list(notebooks.ALONE)
    assert all(len(w) == 1 for w in waves if w[0] in notebooks.ALONE)


def test_a_subset_ignores_dependencies_outside_the_run():
    assert notebooks.schedule(["tab2_ablation", "closed_loop"], 2) == [["tab2_ablation"], ["closed_loop"]]


def _fake_lanes(monkeypatch, tmp_path, scripts: dict):
    """Run the lanes with ``scripts[stem]`` (Python source) in place of each notebook."""
    monkeypatch.setattr(notebooks.paths, "BUILD_DIR", tmp_path)
    monkeypatch.setattr(notebooks, "_command", lambda stem, quick, params: [sys.executable, "-c", scripts[stem]])
    return lambda jobs: notebooks._run_lanes(list(scripts), True, None, jobs)


def test_lanes_run_at_once_and_keep_each_notebooks_log(monkeypatch, tmp_path):
    # two notebooks that each wait for the other's start: they finish only if they ran at once (the
    # 10-minute limit only ends a run that would otherwise wait forever; it is not a speed check)
    a, b = tmp_path / "a.started", tmp_path / "b.started"
    wait = "import pathlib, time\npathlib.Path({me!r}).touch()\nt = time.time()\n" \
           "while not pathlib.Path({other!r}).exists():\n    assert time.time() - t < 600, 'not parallel'\n" \
           "    time.sleep(0.05)\nprint('ran {name}')"
    run = _fake_lanes(monkeypatch, tmp_path, {
        "fig06_sensitivity": wait.format(me=str(a), other=str(b), name="fig06"),
        "fig04_qualitative": wait.format(me=str(b), other=str(a), name="fig04")})
    timings = run(2)
    assert {s for s, _ in timings} == {"fig06_sensitivity", "fig04_qualitative"}
    assert (tmp_path / "logs" / "notebooks" / "fig06_sensitivity_quick.log").read_text().strip() == "ran fig06"


def test_a_failing_notebook_stops_new_starts_and_is_named(monkeypatch, tmp_path):
    run = _fake_lanes(monkeypatch, tmp_path, {
        "tab1_reconstruction": "import sys; print('boom: bad cell'); sys.exit(3)",
        "tab2_ablation": "print('never')",          # waits for tab1 (AFTER), so never starts
        "tab4_runtime": "print('never')"})         # ALONE, after the rest
    with pytest.raises(notebooks.NotebooksFailed, match="tab1_reconstruction.*not started: tab2_ablation, tab4_runtime"):
        run(2)
    assert "boom" in (tmp_path / "logs" / "notebooks" / "tab1_reconstruction_quick.log").read_text()
    assert not (tmp_path / "logs" / "notebooks" / "tab2_ablation_quick.log").exists()


def test_parallel_runs_refuse_parameters_they_cannot_pass():
    with pytest.raises(ValueError, match="SEED only"):
        notebooks._command("tab1_reconstruction", True, {"SEED": 1, "FRAMES": 3})
    assert notebooks._command("tab1_reconstruction", True, {"SEED": 1})[-3:] == ["--quick", "--seed", "1"]


def test_the_cli_refuses_zero_lanes_in_one_line(capsys):
    from studyutils import cli

    assert cli.main(["notebooks", "fig00_dataset", "--jobs", "0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["error: jobs must be at least 1, got 0"]


def test_an_interrupted_run_leaves_no_notebook_process_behind(monkeypatch, tmp_path):
    # the stand-in starts a grandchild (as papermill starts a kernel); the run is interrupted
    pid_file = tmp_path / "grandchild.pid"
    script = ("import subprocess, sys, time, pathlib\n"
              "c = subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(60)'])\n"
              f"pathlib.Path({str(pid_file)!r}).write_text(str(c.pid))\n"
              "time.sleep(60)")
    run = _fake_lanes(monkeypatch, tmp_path, {"fig06_sensitivity": script})
    sleeps = {"n": 0}
    real_sleep = notebooks.time.sleep

    def interrupt_when_started(s):
        real_sleep(s)
        if pid_file.exists() and pid_file.read_text():
            raise KeyboardInterrupt
        sleeps["n"] += 1
        assert sleeps["n"] < 200, "the stand-in never started"

    monkeypatch.setattr(notebooks.time, "sleep", interrupt_when_started)
    with pytest.raises(KeyboardInterrupt):
        run(2)
    import os

    pid = int(pid_file.read_text())
    for _ in range(50):
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            break
        real_sleep(0.1)
    else:
        pytest.fail("the notebook's child process outlived the interrupted run")


def test_a_full_run_of_every_notebook_writes_its_record_and_a_partial_run_does_not(monkeypatch, tmp_path):
    import json

    from studyutils import cli

    # a stand-in for the run (the real one takes an hour or more); the record is the CLI's
    calls = []
    monkeypatch.setattr(notebooks, "run_all", lambda **kw: calls.append(kw) or [("fig00_dataset", 3.0),
                                                                               ("tab4_runtime", 5.0)])
    monkeypatch.setenv("STUDYUTILS_FIGURES_DIR", str(tmp_path / "figures"))
    monkeypatch.setenv("STUDYUTILS_CACHE_DIR", str(tmp_path / "cache"))
    record = tmp_path / "figures" / f"{notebooks.RUN_RECORD}.json"
    assert cli.main(["notebooks", "fig00_dataset"]) == 0 and cli.main(["notebooks", "--quick"]) == 0
    assert not record.exists()  # one notebook, or quick mode, is not the study's run
    (tmp_path / "cache" / "datasets").mkdir(parents=True)
    (tmp_path / "cache" / "datasets" / "ur.npz").write_bytes(b"x")
    assert cli.main(["notebooks", "--jobs", "2"]) == 0
    assert calls[-1]["jobs"] == 2 and calls[-1]["names"] in (None, [])
    rec = json.loads(record.read_text())
    n = rec["numbers"]
    assert n["notebooks_s"] == {"fig00_dataset": 3.0, "tab4_runtime": 5.0} and n["notebook_sum_s"] == 8.0
    assert n["jobs"] == 2 and n["cache_files_at_start"] == 1 and n["nothing_cached"] is False
    assert n["meets_target"] is False  # a run that found a cache does not count, however fast
    assert n["wall_s"] >= 0 and n["target_s"] == notebooks.RUN_TARGET_S
    assert rec["provenance"]["machine"] and "git_commit" in rec["provenance"]
