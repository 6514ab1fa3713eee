"""scripts/compare_figures.py: numbers compared leaf by leaf at a tolerance, timings aside."""

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))

import compare_figures as cf  # noqa: E402


def _write(folder: Path, stem: str, numbers: dict, commit: str) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / f"{stem}.json").write_text(json.dumps({"stem": stem, "numbers": numbers,
                                                     "provenance": {"git_commit": commit}}))


def test_timings_and_provenance_are_left_out_and_numbers_compared_at_the_tolerance():
    old = {"cd_m": [0.5, 0.6], "bench": {"median_ms": 410.0, "peak_mb": 190.0, "points_in": 16913}, "ok": True}
    assert cf.differences(old, {**old, "bench": {"median_ms": 250.0, "peak_mb": 12.0, "points_in": 16913}}) == []
    assert cf.differences(old, {**old, "cd_m": [0.5, 0.6 * (1 + 1e-9)]}) == []
    (path, what, rel), = cf.differences(old, {**old, "cd_m": [0.5, 0.61]})
    assert path == "cd_m[1]" and abs(rel - 0.01 / 0.6) < 1e-12
    assert [d[0] for d in cf.differences(old, {**old, "ok": False, "cd_m": [0.5]})] == ["cd_m", "ok"]
    assert cf.differences({"a": 1}, {"b": 1})[0][1] == "only in old"
    for key in ("median_ms", "ms_all", "wall_s", "train_min", "speedup", "threads", "frames_timed"):
        assert cf.is_timing(key), key
    for key in ("cd_m", "steps", "points_in", "fscore_mean", "rel_ci90", "samples"):
        assert not cf.is_timing(key), key


def test_the_command_reports_each_figure_and_exits_one_on_a_difference(tmp_path):
    _write(tmp_path / "a", "tab", {"cd_m": [0.5], "median_ms": 400.0}, "aaa")
    _write(tmp_path / "b", "tab", {"cd_m": [0.5], "median_ms": 300.0}, "bbb")
    _write(tmp_path / "a", "fig", {"x": 1.0}, "aaa")
    _write(tmp_path / "b", "fig", {"x": 1.5}, "bbb")
    run = lambda *args: subprocess.run([sys.executable, str(ROOT / "scripts" / "compare_figures.py"), *map(str, args)],  # noqa: E731
                                       capture_output=True, text=True)
    res = run(tmp_path / "a", tmp_path / "b")
    assert res.returncode == 1 and "tab: same" in res.stdout and "fig: 1 difference(s)" in res.stdout
    assert run(tmp_path / "a", tmp_path / "b", "--stem", "tab").returncode == 0
    bad = run(tmp_path / "a", tmp_path / "nowhere")
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1
