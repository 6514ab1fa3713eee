"""Config presets and hashing, seeding streams, the figure helper."""

import json

import numpy as np
import pytest

from studyutils.study import config, figures, paths, seeding


def test_presets_exist_and_differ_only_in_budget():
    quick, full, paper = (config.get_preset(n) for n in config.PRESET_NAMES)
    assert quick.preset == "quick" and full.preset == "full" and paper.preset == "paper"
    assert quick.data.points_per_frame < full.data.points_per_frame < paper.data.points_per_frame
    # what is computed stays the same: altitudes and the GT ratio are not budget fields
    for cfg in (quick, paper):
        assert cfg.data.gt_ratio == full.data.gt_ratio
        assert cfg.data.ur_altitude_m == full.data.ur_altitude_m
        assert cfg.data.rm_altitude_m == full.data.rm_altitude_m


def test_unknown_preset_fails_clearly():
    with pytest.raises(ValueError, match="unknown preset 'fast'.*quick, full, paper"):
        config.get_preset("fast")


def test_config_hash_is_stable_and_sensitive():
    a = config.get_preset("full", seed=3)
    b = config.get_preset("full", seed=3)
    assert config.config_hash(a) == config.config_hash(b)
    assert config.config_hash(a) != config.config_hash(config.get_preset("full", seed=4))
    assert config.config_hash(a) != config.config_hash(config.get_preset("quick", seed=3))
    # the hash is a function of the values alone: a golden value pins it across machines
    text = json.dumps(config.to_dict(a), sort_keys=True, separators=(",", ":"))
    import hashlib
    assert config.config_hash(a) == hashlib.sha256(text.encode()).hexdigest()[:12]


def test_config_round_trips_through_dict():
    cfg = config.get_preset("quick", seed=7)
    assert config.from_dict(config.StudyConfig, config.to_dict(cfg)) == cfg
    with pytest.raises(ValueError, match="no field"):
        config.from_dict(config.StudyConfig, {**config.to_dict(cfg), "bogus": 1})


def test_a_sampling_setting_is_one_checked_object_resolved_in_one_order():
    full = config.get_preset("full").model
    base = config.SamplingConfig.of(full)
    assert [getattr(base, f) for f in config.SAMPLING_FIELDS] == [getattr(full, f) for f in config.SAMPLING_FIELDS]
    # the preset's, under what a checkpoint fixes, under what the caller asks (None: not asked)
    fixed = {"guidance": 1.0, "sample_steps": 1}
    got = config.SamplingConfig.resolve(full, fixed, sample_steps=None, merge="far")
    assert (got.guidance, got.sample_steps, got.merge, got.start) == (1.0, 1, "far", full.start)
    assert config.SamplingConfig.resolve(base, fixed, sample_steps=3).sample_steps == 3
    assert config.SamplingConfig.resolve(full) == base
    # the cache key holds what changes a reconstruction: the blend only with a merge
    assert base.key()["surface"] == [full.surface_k, full.surface_weight]
    assert "surface" not in base.updated(merge="none").key()
    assert base.updated(surface_k=3).key() != base.key()
    for bad in ({"sample_steps": 0}, {"sample_steps": 2.5}, {"guidance": -1.0}, {"start": "x"}, {"merge": "y"},
                {"surface_k": -1}, {"surface_weight": 1.5}, {"candidates": 0.5}):
        with pytest.raises(ValueError):
            base.updated(**bad)
        with pytest.raises(ValueError):   # a ModelConfig checks its sampling fields the same way
            config.ModelConfig(**bad)
    with pytest.raises(ValueError, match="unknown sampling setting"):
        base.updated(steps=3)
    # the paper's values are the one set of defaults
    assert config.SamplingConfig.of(config.ModelConfig()) == config.SamplingConfig()


def test_streams_are_reproducible_and_independent():
    a1 = seeding.stream(0, "terrain").normal(size=5)
    a2 = seeding.stream(0, "terrain").normal(size=5)
    b = seeding.stream(0, "sonar").normal(size=5)
    c = seeding.stream(1, "terrain").normal(size=5)
    np.testing.assert_array_equal(a1, a2)
    assert not np.allclose(a1, b) and not np.allclose(a1, c)
    g1 = seeding.torch_generator(0, "train")
    g2 = seeding.torch_generator(0, "train")
    import torch
    assert torch.equal(torch.rand(4, generator=g1), torch.rand(4, generator=g2))
    with pytest.raises(ValueError):
        seeding.stream(-1, "x")
    with pytest.raises(ValueError):
        seeding.stream(0, "")


def test_save_figure_writes_png_and_json_with_provenance(tmp_path, monkeypatch):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    monkeypatch.setenv(paths.ENV_FIGURES_DIR, str(tmp_path))
    fig, ax = plt.subplots()
    ax.plot([0, 1], [0, 1])
    cfg = config.get_preset("quick", seed=5)
    png = figures.save_figure(fig, "demo", {"cd_m": np.float64(0.5), "bad": float("nan"), "arr": np.arange(3)}, cfg)
    assert png == tmp_path / "demo.png" and png.stat().st_size > 1000
    payload = json.loads((tmp_path / "demo.json").read_text())
    assert payload["numbers"] == {"cd_m": 0.5, "bad": None, "arr": [0, 1, 2]}
    prov = payload["provenance"]
    assert prov["preset"] == "quick" and prov["seed"] == 5
    assert prov["config_hash"] == config.config_hash(cfg)
    assert prov["packages"]["numpy"] == np.__version__
    assert figures.load_numbers("demo", tmp_path)["cd_m"] == 0.5
    with pytest.raises(ValueError):
        figures.save_numbers("a/b", {})


def test_only_the_full_preset_writes_to_the_committed_figures_by_default(tmp_path, monkeypatch):
    monkeypatch.delenv(paths.ENV_FIGURES_DIR, raising=False)
    monkeypatch.setattr(paths, "ROOT", tmp_path)
    monkeypatch.setattr(paths, "BUILD_DIR", tmp_path / "build")
    for preset, folder in (("quick", "build/figures"), ("paper", "build/figures"), ("full", "figures")):
        path = figures.save_numbers(f"demo_{preset}", {"x": 1}, config.get_preset(preset))
        assert path == tmp_path / folder / f"demo_{preset}.json"
    assert figures.save_numbers("demo_none", {"x": 1}) == tmp_path / "figures" / "demo_none.json"
    monkeypatch.setenv(paths.ENV_FIGURES_DIR, str(tmp_path / "mine"))
    assert figures.save_numbers("demo_set", {"x": 1}, config.get_preset("quick")).parent == tmp_path / "mine"


def test_override_sets_typed_fields_and_refuses_bad_ones():
    from studyutils.study.config import get_preset, override

    cfg = override(get_preset("full"), ["model.attention_depth=2", "model.voxel_m=1", "model.widths=[8,8,16,16,32]"])
    assert cfg.model.attention_depth == 2 and cfg.model.voxel_m == 1.0 and cfg.model.widths == (8, 8, 16, 16, 32)
    assert cfg.data == get_preset("full").data
    for bad, match in (("model.depth=2", "no field"), ("voxel=1", "section.field"), ("preset.x=1", "no field"),
                       ("model.attention_depth=two", "takes a int"), ("model.variant=foo", "unknown variant")):
        with pytest.raises(ValueError, match=match):
            override(cfg, [bad])


def test_dirty_check_leaves_the_figures_folder_out(monkeypatch, tmp_path):
    """A run of every notebook rewrites figures/ as it goes: that is not a change of the code."""
    monkeypatch.delenv("STUDYUTILS_FIGURES_DIR", raising=False)
    assert figures._outputs_excluded() == [":(exclude)figures"]
    monkeypatch.setenv("STUDYUTILS_FIGURES_DIR", str(tmp_path))  # outside the repository: nothing to leave out
    assert figures._outputs_excluded() == []


# ------------------------------------------------------------------ the ground floor imports nothing above it
def _upper_imports(source: str, package: str = "studyutils.study") -> list[str]:
    """Imports of any studyutils module outside studyutils.study (sim, recon, nav, io, bench, cli)
    anywhere in ``source`` (module level or in a function), absolute or relative, including
    ``importlib.import_module`` / ``__import__`` on a literal name."""
    import ast

    def upward(name: str) -> bool:
        parts = name.split(".")
        return len(parts) >= 2 and parts[0] == "studyutils" and parts[1] != "study" and not parts[1].startswith("__")

    found = []
    for node in ast.walk(ast.parse(source)):
        names = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # relative: resolve against the package
                parts = package.split(".")
                base = ".".join(parts[:len(parts) - node.level + 1] + ([base] if base else []))
            names = [base] + [f"{base}.{a.name}" for a in node.names]
        elif isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant):
            func = node.func
            fname = func.attr if isinstance(func, ast.Attribute) else getattr(func, "id", "")
            if fname in ("import_module", "__import__") and isinstance(node.args[0].value, str):
                names = [node.args[0].value]
        hits = [name for name in names if upward(name)]
        if hits:
            found.append(f"line {node.lineno}: {hits[0]}")
    return found


def test_the_import_checker_catches_every_form():
    # the checker itself: each form of an upward import is caught, the allowed ones are not
    assert _upper_imports("from studyutils.sim import dataset")
    assert _upper_imports("def f():\n    from studyutils.nav.ptm import TerrainMap\n")
    assert _upper_imports("import studyutils.recon.train as t")
    assert _upper_imports("from studyutils import io")
    assert _upper_imports("from studyutils import bench")
    assert _upper_imports("from ..nav import ptm")
    assert _upper_imports("import importlib\nimportlib.import_module('studyutils.sim.sonar')")
    assert not _upper_imports("from studyutils.study import paths\nfrom . import config\nimport numpy as np\n"
                              "from studyutils import __version__\nimport studyutils.study.figures")


def test_study_imports_nothing_from_the_layers_above():
    """study/ is the ground floor (paths, config, seeding, figures, stats): io -> sim -> recon -> nav
    and the benchmarks build on it, so none of its modules may import them, not even inside a function."""
    from studyutils.study import paths

    sources = sorted((paths.ROOT / "studyutils" / "study").glob("*.py"))
    assert len(sources) >= 5, sources
    offenders = {p.name: hits for p in sources if (hits := _upper_imports(p.read_text()))}
    assert not offenders, f"studyutils/study imports from the layers above it: {offenders}"
