"""The shared training loop on a toy least-squares recipe: budget, epochs, log, checkpoints, resume, export."""

import json
from dataclasses import replace

import numpy as np
import pytest
import torch

from studyutils.recon import loop
from studyutils.study.config import get_preset, to_dict


def _recipe(cfg, seen, lr=lambda epoch: 0.1 * 0.5 ** epoch, seed=0, **kw):
    """Fit y = x . (1, 2, 3) on 4 "frames" of 8 points each; ``seen`` records (frame, loss) per step."""
    torch.manual_seed(seed)
    net = torch.nn.Linear(3, 1)
    data = np.random.default_rng(1).normal(size=(4, 8, 3))
    x = torch.tensor(data, dtype=torch.float32)
    y = x @ torch.tensor([1.0, 2.0, 3.0])
    gen = torch.Generator().manual_seed(5)

    def loss(i):
        net.train()
        noise = 1e-3 * torch.randn(8, generator=gen)
        value = ((net(x[i])[:, 0] - y[i] - noise) ** 2).mean()
        seen.append((i, value.item()))
        return value

    return loop.Recipe("toy_run", cfg, net, torch.optim.Adam(net.parameters(), lr=0.1), np.arange(4),
                       np.random.default_rng(2), loss=loss, lr=lr, meta={"family": "toy"},
                       payload=lambda meta: {"format": 1, "config": to_dict(cfg), "meta": meta},
                       sidecar=lambda meta: {"meta": meta, "parameters": 4}, gen=gen, **kw)


def _cfg(steps, **kw):
    cfg = get_preset("quick")
    return replace(cfg, train=replace(cfg.train, max_steps=steps, max_minutes=60.0, log_every_steps=2,
                                      checkpoint_every_steps=3, **kw))


def test_steps_epochs_log_and_export(tmp_path):
    seen = []
    r = _recipe(_cfg(7), seen)
    final = loop.run(r, tmp_path / "run", tmp_path / "export", progress=False)
    assert final == tmp_path / "export" / "toy_run.pt"
    frames = [i for i, _ in seen]
    assert len(frames) == 7 and sorted(frames[:4]) == [0, 1, 2, 3]  # one epoch is one pass over the frames
    losses = [v for _, v in seen]
    log = json.loads((tmp_path / "export" / "toy_run.json").read_text())["meta"]["log"]
    assert [row["step"] for row in log] == [2, 4, 6] and [row["epoch"] for row in log] == [0, 0, 1]
    assert [row["lr"] for row in log] == [0.1, 0.1, 0.05]
    np.testing.assert_allclose([row["loss"] for row in log], [np.mean(losses[k:k + 2]) for k in (0, 2, 4)],
                               rtol=0, atol=0)
    assert losses[-1] < losses[0]  # it learns
    csv_lines = (tmp_path / "run" / "log.csv").read_text().splitlines()
    assert csv_lines[0] == "step,epoch,lr,loss,elapsed_s" and len(csv_lines) == 4
    exported = torch.load(final, weights_only=False)
    assert "optimizer" not in exported and not set(loop.RNG_KEYS) & set(exported["meta"])
    assert all(v.dtype == torch.float16 for v in exported["model"].values())
    torch.testing.assert_close(exported["model"]["weight"], r.net.weight.detach().half(), rtol=0, atol=0)
    last = torch.load(tmp_path / "run" / "last.pt", weights_only=False)
    assert last["meta"]["step"] == 7 and last["meta"]["epoch"] == 1 and "optimizer" in last
    assert last["meta"]["rng_state"] == r.rng.bit_generator.state
    assert torch.equal(torch.tensor(last["meta"]["torch_rng_state"], dtype=torch.uint8), r.gen.get_state())


def test_resume_continues_from_last_with_the_stored_weights_and_refuses_another_config(tmp_path):
    loop.run(_recipe(_cfg(7), []), tmp_path / "run", tmp_path, progress=False)
    stored = torch.load(tmp_path / "run" / "last.pt", weights_only=False)
    seen = []
    # a fresh network (another init seed) and lr 0: what the resumed run ends with is what it loaded
    r = _recipe(_cfg(10), seen, lr=lambda epoch: 0.0, seed=9)
    loop.run(r, tmp_path / "run", tmp_path, progress=False)
    assert len(seen) == 3
    last = torch.load(tmp_path / "run" / "last.pt", weights_only=False)
    assert last["meta"]["step"] == 10 and [row["step"] for row in last["meta"]["log"]] == [2, 4, 6, 8, 10]
    assert last["meta"]["log"][:3] == stored["meta"]["log"]
    for k, v in stored["model"].items():
        torch.testing.assert_close(last["model"][k], v, rtol=0, atol=0)
    # the budget may grow; the model may not change
    with pytest.raises(ValueError, match=r"another config.*\n  train.lr: checkpoint 0.001 vs expected 0.5"):
        loop.run(_recipe(replace(_cfg(12), train=replace(_cfg(12).train, lr=0.5)), []), tmp_path / "run", tmp_path,
                 progress=False)
    with pytest.raises(ValueError, match="net_config.width"):
        loop.run(_recipe(_cfg(12), [], resume_diff=lambda payload: ["net_config.width: checkpoint 1 vs expected 2"]),
                 tmp_path / "run", tmp_path, progress=False)
    fresh = []
    loop.run(_recipe(_cfg(2), fresh), tmp_path / "run", tmp_path, resume=False, progress=False)
    assert len(fresh) == 2 and torch.load(tmp_path / "run" / "last.pt", weights_only=False)["meta"]["step"] == 2


def test_a_spent_time_budget_stops_before_the_first_step(tmp_path):
    seen = []
    cfg = _cfg(5)
    cfg = replace(cfg, train=replace(cfg.train, max_minutes=0.0))
    loop.run(_recipe(cfg, seen), tmp_path / "run", tmp_path, progress=False)
    assert seen == [] and torch.load(tmp_path / "toy_run.pt", weights_only=False)["meta"]["step"] == 0


def test_validation_keeps_the_best_weights_stops_on_patience_and_resumes_its_history(tmp_path):
    """Train as long as validation improves: scripted scores 5, 4, 4.5, 3.999, 4.2 with patience 2 and
    min_improvement 1 %: the best is the second (3.999 is not 1 % lower than 4), the run stops at
    the fourth validation, and the export holds the weights of the second."""
    scores = iter([5.0, 4.0, 4.5, 3.999, 4.2])
    weights = {}

    def validate(r):
        torch.randn(7)  # the global torch stream: forked, so it does not move
        weights[int(len(weights) + 1) * 2] = r.net.weight.detach().clone()
        return next(scores)

    cfg = _cfg(100, validate_every_steps=2, patience=2, min_improvement=0.01)
    r = _recipe(cfg, [])
    r.validate = lambda: validate(r)
    state = torch.get_rng_state()
    final = loop.run(r, tmp_path / "run", tmp_path / "export", progress=False)
    assert torch.equal(torch.get_rng_state(), state)
    meta = torch.load(final, weights_only=False)["meta"]
    assert [v["step"] for v in meta["validation"]] == [2, 4, 6, 8]
    assert [v["best"] for v in meta["validation"]] == [True, True, False, False]
    assert meta["step"] == 4 and meta["run_steps"] == 8 and meta["train_s"] <= meta["run_train_s"]
    torch.testing.assert_close(torch.load(final, weights_only=False)["model"]["weight"], weights[4].half(),
                               rtol=0, atol=0)
    assert torch.load(tmp_path / "run" / "best.pt", weights_only=False)["meta"]["step"] == 4
    # a resumed run keeps the history: with a larger patience it goes on, finds a new best at step
    # 10, and stops three validations later
    r2 = _recipe(replace(cfg, train=replace(cfg.train, patience=3)), [])
    r2.validate = lambda: 3.0
    final = loop.run(r2, tmp_path / "run", tmp_path / "export", progress=False)
    meta = torch.load(final, weights_only=False)["meta"]
    assert [v["step"] for v in meta["validation"]] == list(range(2, 17, 2)) and meta["step"] == 10


def test_a_run_stopped_by_its_budget_validates_its_last_weights(tmp_path):
    cfg = _cfg(5, validate_every_steps=2, patience=5)
    r = _recipe(cfg, [])
    calls = []
    r.validate = lambda: calls.append(1) or 10.0 - len(calls)
    final = loop.run(r, tmp_path / "run", tmp_path / "export", progress=False)
    meta = torch.load(final, weights_only=False)["meta"]
    assert [v["step"] for v in meta["validation"]] == [2, 4, 5] and meta["step"] == 5
    nan = _recipe(cfg, [])
    nan.validate = lambda: float("nan")
    final = loop.run(nan, tmp_path / "run2", tmp_path / "export2", progress=False)
    meta = torch.load(final, weights_only=False)["meta"]
    assert not any(v["best"] for v in meta["validation"]) and meta["step"] == 5  # no best: the last weights


def test_a_run_resumed_without_validation_scores_its_starting_weights_first(tmp_path):
    loop.run(_recipe(_cfg(3), []), tmp_path / "run", tmp_path, progress=False)
    r = _recipe(_cfg(6, validate_every_steps=4, patience=5), [])
    r.validate = lambda: 1.0
    final = loop.run(r, tmp_path / "run", tmp_path, progress=False)
    assert [v["step"] for v in torch.load(final, weights_only=False)["meta"]["validation"]] == [3, 4, 6]


def test_a_run_without_past_frames_does_not_replace_the_context_model(tmp_path):
    """`train --variant ours` without --name would export to <set>_ours_<preset>.pt, the study's
    Ours (4 past frames): refused in one line before any training."""
    import shutil

    from studyutils.recon.checkpoint import shipped_checkpoint
    from studyutils.recon.train import train
    from studyutils.study.config import get_preset

    shutil.copy(shipped_checkpoint("ur", "ours", "quick"), tmp_path / "ur_ours_quick.pt")
    shutil.copy(shipped_checkpoint("ur", "ours", "quick").with_suffix(".json"), tmp_path / "ur_ours_quick.json")
    with pytest.raises(ValueError, match="trained with 4 past frames, this run has 0: give the run a --name"):
        train(get_preset("quick"), "ur", out_dir=tmp_path / "run", export_dir=tmp_path, progress=False)
