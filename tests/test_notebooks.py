"""Notebook contract (without running) and one papermill quick run per notebook."""

import json
import re

import jupytext
import pytest

from studyutils.study import notebooks, paths

NOTEBOOKS = notebooks.notebook_paths()
IDS = [p.stem for p in NOTEBOOKS]
HEADER_FIELDS = ("Reproduces", "Claim checked", "Deviations", "Outputs", "Runtime")


def test_there_are_notebooks():
    assert NOTEBOOKS, "no notebooks/*.py found"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=IDS)
def test_notebook_contract(path):
    nb = jupytext.read(path)
    cells = nb.cells
    # 1. a markdown header naming what it reproduces, the claim, deviations, outputs, runtime
    assert cells[0].cell_type == "markdown" and cells[0].source.startswith("# ")
    for field in HEADER_FIELDS:
        assert f"**{field}" in cells[0].source, f"{path.name}: header lacks '{field}'"
    # 2. exactly one parameters cell holding only typed knobs, QUICK and SEED among them
    params = [c for c in cells if "parameters" in c.metadata.get("tags", [])]
    assert len(params) == 1, f"{path.name}: needs exactly one cell tagged 'parameters'"
    lines = [l for l in params[0].source.splitlines() if l.strip() and not l.strip().startswith("#")]
    assert all(re.match(r"^[A-Z_][A-Z0-9_]*: \w+ = .+$", l) for l in lines), lines
    names = {l.split(":")[0] for l in lines}
    assert {"QUICK", "SEED"} <= names
    # 3. project code only from studyutils (third-party numerics and plotting are fine)
    code = "\n".join(c.source for c in cells if c.cell_type == "code")
    for mod in re.findall(r"^\s*(?:from|import)\s+([\w.]+)", code, flags=re.M):
        assert mod.split(".")[0] in {"studyutils", "numpy", "matplotlib"}, f"{path.name} imports {mod}"
    # 4. figures through the helper; 5. a final check of the paper's claim
    assert "figures.save_" in code, f"{path.name} saves no figure through studyutils.study.figures"
    checks = [c for c in cells if c.cell_type == "code" and re.search(r"^assert ", c.source, flags=re.M)]
    assert checks, f"{path.name} has no cell asserting its claim"
    last_code = [c for c in cells if c.cell_type == "code"][-2:]
    assert any(c is checks[-1] for c in last_code), f"{path.name}: the claim check must be at the end"


@pytest.mark.notebook
@pytest.mark.parametrize("path", NOTEBOOKS, ids=IDS)
def test_notebook_runs_quick(path):
    figures = paths.BUILD_DIR / "figures"
    out = notebooks.run_notebook(path, quick=True, out_dir=paths.BUILD_DIR / "executed", figures_dir=figures)
    executed = json.loads(out.read_text())
    errors = [o for c in executed["cells"] for o in c.get("outputs", []) if o.get("output_type") == "error"]
    assert not errors
    assert any(figures.glob(f"{path.stem}*.png")), f"{path.stem} wrote no figure to {figures}"


@pytest.mark.notebook
def test_every_claim_resolves_in_the_quick_outputs(tmp_path):
    """After the quick runs above, every claim of the summary finds its notebook's numbers."""
    from studyutils.study import claims

    figures = paths.BUILD_DIR / "figures"
    rows = claims.summary(figures)
    unresolved = [r["claim"] for r in rows if isinstance(r["holds"], str)
                  and ("in the notebook's numbers" in r["holds"] or "is missing" in r["holds"])]
    assert not unresolved, f"claims whose key is missing from their notebook's JSON: {unresolved}"



def test_claims_summary_writes_its_table_and_refreshes_the_readme(tmp_path):
    from studyutils.study import claims

    readme = tmp_path / "README.md"
    readme.write_text("intro\n<!-- summary:begin -->\nold summary\n<!-- summary:end -->\nmiddle\n"
                      "<!-- claims:begin -->\nold table\n<!-- claims:end -->\n"
                      "<!-- runtime:begin -->\nold runtime\n<!-- runtime:end -->\nrest\n")
    rows = claims.write(tmp_path, readme)  # an empty folder: nothing was run
    assert len(rows) == len(claims.CLAIMS) and all(r["holds"].startswith("not checked") for r in rows)
    text = readme.read_text()
    assert "old table" not in text and "old summary" not in text and text.startswith("intro\n") and text.endswith("rest\n")
    assert "old runtime" not in text and "`tab4_runtime` has not been run" in text
    assert "\nmiddle\n" in text and text.count("* **") == len(claims.HEADLINES)  # every headline, unchecked
    assert f"0 of {len(rows)} claims hold" in text
    assert (tmp_path / "claims_summary.md").is_file() and (tmp_path / "claims_summary.png").is_file()


def test_the_runtime_paragraph_names_the_processor_and_the_last_full_run(tmp_path, monkeypatch):
    import json
    import shutil

    from studyutils.study import claims, notebooks

    for name in ("tab4_runtime.json", "tab4_runtime_steps.json"):
        shutil.copy(paths.ROOT / "figures" / name, tmp_path / name)
    t4 = json.loads((tmp_path / "tab4_runtime.json").read_text())
    t4["numbers"]["bench"]["encoder"]["processor"] = "Test CPU 9000"
    (tmp_path / "tab4_runtime.json").write_text(json.dumps(t4))
    cpus = t4["numbers"]["bench"]["encoder"]["cpus"]
    text = claims.runtime(tmp_path)
    assert f"{cpus}-core CPU (Test CPU 9000; `figures/tab4_runtime.json`" in text
    assert "make_figures.json" not in text  # no full run recorded yet
    monkeypatch.setenv("STUDYUTILS_FIGURES_DIR", str(tmp_path))
    notebooks.write_run_record([("fig00_dataset", 60.0)], 2700.0, 2, 0)
    text = claims.runtime(tmp_path)
    assert "took 45 min of wall time in 2 lanes, with nothing cached (target: 30 min from nothing cached)" in text
