"""Any density in: whole pings, thinned inputs, and sampling settings chosen on validation."""

import numpy as np
import pytest

from studyutils.recon import methods, validation
from studyutils.recon.checkpoint import shipped_checkpoint
from studyutils.study import config


def test_survey_pings_hold_every_dataset_frame(quick_ur):
    from studyutils.sim.pings import survey_pings

    cfg, ds = quick_ur
    pings = survey_pings(cfg, "ur")
    assert len(pings) == len(ds)
    for i in (0, len(ds) // 2, len(ds) - 1):
        assert len(pings[i]) == ds.n_returns[i] >= ds.points.shape[1] // 2
        ping = {tuple(p) for p in pings[i].astype(np.float32)}
        assert all(tuple(p) in ping for p in ds.points[i])   # the N returns are drawn from the ping
    again = survey_pings(cfg, "ur")                            # from the cache: the same arrays
    np.testing.assert_array_equal(again[3], pings[3].astype(np.float32).astype(np.float64))


def test_input_frames_at_each_density(quick_ur):
    cfg, ds = quick_ur
    cur, prev = methods.input_frames(ds, 5, cfg)
    np.testing.assert_array_equal(cur, ds.points[5])
    n = ds.points.shape[1] // 3
    cur, prev = methods.input_frames(ds, 5, cfg, density=n, seed=0)
    assert len(cur) == len(prev) == n
    again, _ = methods.input_frames(ds, 5, cfg, density=n, seed=0)
    np.testing.assert_array_equal(cur, again)                  # seeded
    ping, _ = methods.input_frames(ds, 5, cfg, density="ping")
    assert len(ping) == ds.n_returns[5]
    for bad in (0, -3, "all", 2.5, True):
        with pytest.raises(ValueError, match="density"):
            methods.input_frames(ds, 5, cfg, density=bad)


def test_reconstructions_keep_the_output_size_at_every_density(quick_ur):
    cfg, ds = quick_ur
    m = cfg.data.points_per_frame * cfg.data.gt_ratio
    for d in (50, None, "ping"):
        for method in ("mid_i", "ours"):
            out = methods.reconstruct_frames(method, ds, [7], cfg, density=d, cache=False)
            assert out[0].shape == (m, 3) and np.isfinite(out[0]).all()
    gated = methods.reconstruct_frames("gated", ds, [7], cfg, density="ping", cache=False)[0]
    assert len(gated) <= ds.n_returns[7]


def test_choose_takes_the_fewest_steps_within_tolerance():
    def run(w, s, cd):
        return {"guidance": w, "steps": s, "cd_mean": cd}

    sweep = {"best_guidance": 4.0, "grid": {
        "a": run(4.0, 3, 1.10), "b": run(4.0, 5, 1.015), "c": run(4.0, 10, 1.005), "d": run(4.0, 20, 1.00),
        "e": run(1.0, 10, 1.20)}}
    pick = validation.choose(sweep, tolerance=0.02)
    assert (pick["guidance"], pick["steps"], pick["reference_steps"]) == (4.0, 5, 20)
    assert validation.choose(sweep, tolerance=0.0)["steps"] == 20
    with pytest.raises(ValueError, match="no run"):
        validation.choose({"best_guidance": 9.0, "grid": sweep["grid"]})


@pytest.mark.parametrize("stem", ["ur_ours_paper", "ur_ours", "rm_ours_paper", "rm_ours"])
def test_full_preset_samples_within_tolerance_of_what_validation_chose(stem):
    """One sampling setting (the full preset's guidance and steps) serves every model. It is the
    choice `python -m studyutils validate` made for the URTerrain-like Ours (paper); for every
    other validated model the preset's setting must be in its sweep and score within the sweep's
    tolerance of its own choice on its validation frames."""
    family, method = stem.split("_", 1)
    record = validation.read(shipped_checkpoint(family, method, "full"))
    if record is None:
        pytest.skip(f"{stem}_full has not been validated")
    full = config.get_preset("full").model
    assert record["split"] == "val" and record["preset"] == "full" and record["dataset"] == family
    if stem == "ur_ours_paper":
        assert (full.guidance, full.sample_steps) == (record["chosen"]["guidance"], record["chosen"]["steps"])
    key = f"w={full.guidance:g},steps={full.sample_steps}"
    assert key in record["grid"], f"the preset's {key} is not in {stem}'s sweep"
    tol = record["chosen"]["tolerance"]
    assert record["grid"][key]["cd_mean"] <= record["chosen"]["cd_mean"] * (1 + tol)


@pytest.mark.slow
def test_ours_improves_on_its_gated_input_on_every_test_frame_at_every_density(quick_ur):
    """Quick preset (the full-preset version is tab1's density table): on every test
    frame, thinned to a quarter of N, as the dataset holds it and as the whole ping, the shipped
    Ours' output has a lower CD than its own gated input."""
    cfg, ds = quick_ur
    if not methods.available("ours", cfg, "ur"):
        pytest.skip("no shipped quick Ours checkpoint")
    idx = ds.indices("test")
    for d in (cfg.data.points_per_frame // 4, None, "ping"):
        ours = methods.evaluate("ours", ds, idx, cfg, density=d, cache=False)
        gated = methods.evaluate("gated", ds, idx, cfg, density=d, cache=False)
        worse = [(int(i), round(a, 3), round(b, 3)) for i, a, b in zip(idx, ours["cd_m"], gated["cd_m"]) if a >= b]
        assert not worse, f"density {d}: (frame, CD ours, CD gated input) where ours is not lower: {worse}"


def test_a_whole_ping_reconstructs_in_bounded_memory():
    """16,000 input points through the shipped full-preset Ours (20,000 out, guidance on)
    stay within 512 MiB above the process's resident memory: no step holds an input-by-input or
    output-by-input dense array (a 16,000 x 16,000 float32 distance matrix alone is 1 GiB)."""
    import torch

    from studyutils.bench import _peak_mb, _rss_mb
    from studyutils.recon.checkpoint import load_checkpoint

    path = shipped_checkpoint("ur", "ours", "full")
    if not path.exists():
        pytest.skip("no shipped full Ours checkpoint")
    recon, _, _ = load_checkpoint(path)
    rng = np.random.default_rng(0)
    xy = rng.uniform([-80.0, -12.0], [80.0, 12.0], (16000, 2))             # a swath-shaped footprint
    ping = np.column_stack([xy, 50 + 2 * np.sin(xy[:, 0] / 6) + 0.05 * rng.standard_normal(16000)])
    c = recon.prepare(ping)
    assert len(c) >= 15000                                                  # the gate keeps the ping
    base = _rss_mb()
    out = recon.reconstruct(c, c, recon.sampling.updated(sample_steps=2), generator=torch.Generator().manual_seed(0), points=20000)
    extra = _peak_mb() - base
    assert out.shape == (20000, 3) and np.isfinite(out).all()
    assert extra < 512, f"peak {extra:.0f} MiB above the resident set for a 16,000-point frame"
