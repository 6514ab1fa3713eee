"""The distilled sampler: its one-step path equals the solver's, and a distillation run exports a
checkpoint that loads and reconstructs at its own sampler."""

import json
import subprocess
from dataclasses import replace
import sys

import numpy as np
import pytest
import torch

from studyutils.recon import pipeline
from studyutils.study.config import get_preset


def _frame(seed=0, n=300):
    rng = np.random.default_rng(seed)
    xy = rng.uniform(-20, 20, size=(n, 2))
    return np.column_stack([xy, 0.1 * np.sin(xy[:, 0] / 5) + rng.normal(0, 0.02, n)])


def _recon():
    cfg = get_preset("quick")
    torch.manual_seed(0)
    return pipeline.Reconstructor(cfg.model, cfg.data.points_per_frame, cfg.data.gt_ratio)


def test_one_step_equals_the_solver_at_one_step():
    recon = _recon()
    cond, prev = recon.prepare(_frame(0)), recon.prepare(_frame(1))
    noise = torch.randn((900, 3), generator=torch.Generator().manual_seed(3))
    solver = recon.generate(cond, prev, recon.sampling.updated(sample_steps=1, guidance=1.0), points=900, noise=noise)
    with torch.no_grad():
        one, rows = recon.one_step(cond, prev, noise)
    assert rows is None
    assert np.abs(solver - one.numpy()).max() < 1e-4
    assert np.abs(solver - recon.generate(cond, prev, recon.sampling.updated(sample_steps=1, guidance=1.0), points=900, noise=-noise)).max() > 1e-2


def test_one_step_carries_gradients_to_the_network():
    recon = _recon()
    recon.net.eval()
    cond, prev = recon.prepare(_frame(0)), recon.prepare(_frame(1))
    out, _ = recon.one_step(cond, prev, torch.randn((600, 3), generator=torch.Generator().manual_seed(1)))
    out.pow(2).sum().backward()
    grads = [p.grad for p in recon.net.parameters() if p.grad is not None]
    assert grads and any(float(g.abs().sum()) > 0 for g in grads)


def test_one_step_with_candidates_runs_the_kept_starts_as_the_solver_does():
    recon = _recon()
    recon.cfg = replace(recon.cfg, guidance=1.0, sample_steps=1, candidates=2.0)
    recon.net.eval()   # as at sampling (one_step leaves the mode to its caller)
    cond, prev = recon.prepare(_frame(0)), recon.prepare(_frame(1))
    m = 400   # 300 input points: the merge adds 100, so 2 x 100 starts run
    noise = torch.randn((m, 3), generator=torch.Generator().manual_seed(3))
    with torch.no_grad():
        one, rows = recon.one_step(cond, prev, noise)
    assert recon.sampling.starts(len(cond), m) == 2 * (m - len(cond)) == len(rows) == len(one)
    solver = recon.generate(cond, prev, recon.sampling, points=m, noise=noise[torch.from_numpy(rows)])
    assert np.abs(solver - one.numpy()).max() < 1e-4
    assert recon.reconstruct(cond, prev, recon.sampling, torch.Generator().manual_seed(0), points=m).shape == (m, 3)


def test_a_given_start_is_the_generators_draw():
    recon = _recon()
    cond, prev = recon.prepare(_frame(0)), recon.prepare(_frame(1))
    drawn = recon.generate(cond, prev, recon.sampling.updated(sample_steps=2, guidance=2.0), points=500, generator=torch.Generator().manual_seed(9))
    noise = torch.randn((500, 3), generator=torch.Generator().manual_seed(9))
    given = recon.generate(cond, prev, recon.sampling.updated(sample_steps=2, guidance=2.0), points=500, noise=noise)
    assert np.array_equal(drawn, given)


def test_pudm_has_no_one_step_sampler():
    cfg = get_preset("quick")
    recon = pipeline.Reconstructor(replace(cfg.model, variant="pudm"), cfg.data.points_per_frame, cfg.data.gt_ratio)
    with pytest.raises(ValueError, match="PUDM"):
        recon.one_step(_frame(0), None, torch.zeros((10, 3)))


@pytest.mark.parametrize("argv, words", [(["--variant", "pudm"], "pure noise"), (["--preset", "nope"], "unknown preset"),
                                         (["--draws", "0"], "--draws")])
def test_the_command_refuses_bad_options_in_one_line(argv, words):
    res = subprocess.run([sys.executable, "-m", "studyutils", "distill", "--dataset", "ur", *argv],
                         capture_output=True, text=True)
    assert res.returncode == 2
    assert words in res.stderr and len(res.stderr.strip().splitlines()) == 1


@pytest.mark.slow
def test_a_quick_distillation_exports_a_student_that_runs_at_its_own_sampler(quick_ur, tmp_path, monkeypatch):
    from studyutils.recon import methods
    from studyutils.recon.checkpoint import checkpoint_sampler, load_checkpoint, shipped_checkpoint
    from studyutils.recon.distill import distil

    cfg, ds = quick_ur
    teacher = shipped_checkpoint("ur", "ours", "quick")
    out = distil(teacher, "ur", draws=1, out_dir=tmp_path / "run", export_dir=tmp_path / "export", progress=False)
    assert out.name == "ur_ours_quick_distilled.pt"
    recon, scfg, payload = load_checkpoint(out)
    assert (scfg.model.sample_steps, scfg.model.guidance) == (1, 1.0)   # the preset's 4 steps, w = 4 do not replace them
    assert checkpoint_sampler(out) == {"guidance": 1.0, "sample_steps": 1, "candidates": 3.0}
    assert scfg.model.candidates == 3.0
    side = json.loads(out.with_suffix(".json").read_text())
    teacher_cfg = load_checkpoint(teacher)[1]
    assert side["meta"]["distilled"]["teacher_sampler"] == {"guidance": teacher_cfg.model.guidance,
                                                            "sample_steps": teacher_cfg.model.sample_steps}
    assert side["meta"]["init"]["file"] == teacher.name
    assert [v["step"] for v in side["meta"]["validation"]][0] == 0   # the teacher at one step competed
    # reconstruct_frames runs the student at its own steps and guidance, not the preset's
    from studyutils.study import paths

    seen, generate = [], pipeline.Reconstructor.generate

    def spy(self, cond, prev=None, sampling=None, *args, **kwargs):
        seen.append((sampling.sample_steps, sampling.guidance, sampling.candidates))
        return generate(self, cond, prev, sampling, *args, **kwargs)

    monkeypatch.setattr(paths, "CHECKPOINTS_DIR", tmp_path / "export")
    monkeypatch.setattr(pipeline.Reconstructor, "generate", spy)
    i = int(ds.indices("val")[0])
    (points,) = methods.reconstruct_frames("ours", ds, [i], cfg, tag="distilled", cache=False)
    assert seen == [(1, 1.0, 3.0)] and points.shape == (cfg.data.points_out, 3)
