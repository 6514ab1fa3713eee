"""Survey reconstruction: the streaming iter_survey against the former list-based loop (the
paper's X_{i-1} alone) and against the dataset harness (past frames joined to the condition),
on the quick checkpoint."""

import numpy as np
import pytest

from studyutils.recon.survey import iter_survey, reconstruct_survey
from studyutils.recon.checkpoint import load_checkpoint, shipped_checkpoint
from studyutils.study.seeding import torch_generator


@pytest.fixture(scope="module")
def recon():
    return load_checkpoint(shipped_checkpoint("ur", "ours", "quick"), device="cpu")[0]


def _survey(n_frames=3, m=160):
    """Frames of a smooth seabed 50 m below the sensor, 4 m apart along x, with a small yaw each."""
    rng = np.random.default_rng(0)
    frames, poses = [], []
    for k in range(n_frames):
        xy = rng.uniform(-15, 15, (m, 2))
        frames.append(np.column_stack([xy, 50 + 0.3 * np.sin(xy[:, 0] / 5) + 0.1 * rng.normal(size=m)]))
        c, s = np.cos(0.05 * k), np.sin(0.05 * k)
        pose = np.eye(4)
        pose[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
        pose[:3, 3] = [4.0 * k, 0.5 * k, 0.2 * k]
        poses.append(pose)
    return frames, np.stack(poses)


def _former(recon, frames, poses, seed, steps, points):
    """The loop reconstruct_survey ran before iter_survey (studyutils.recon.train, commit a247a2a)."""
    out = []
    for i in range(len(frames)):
        cond = recon.prepare(np.asarray(frames[i], np.float64))
        j = max(i - 1, 0)
        rel = np.linalg.inv(poses[i]) @ poses[j]
        prev = recon.prepare(np.asarray(frames[j], np.float64) @ rel[:3, :3].T + rel[:3, 3])
        out.append(recon.reconstruct(cond, prev, recon.sampling.updated(sample_steps=steps), torch_generator(seed, f"reconstruct/{i}/noise"),
                                     points=points))
    return out


def test_iter_survey_equals_the_former_loop_bit_for_bit_and_reads_one_frame_per_output(recon):
    frames, poses = _survey()
    want = _former(recon, frames, poses, seed=3, steps=2, points=200)
    pulled = []

    def source():
        for k, f in enumerate(frames):
            pulled.append(k)
            yield f

    it = iter_survey(recon, source(), iter(poses), seed=3, sampling=recon.sampling.updated(sample_steps=2), points=200, past=0)
    got = []
    for k in range(len(frames)):
        got.append(next(it))
        assert pulled == list(range(k + 1))  # frame k+1 is not read before output k is out
    assert next(it, None) is None
    listed = list(iter_survey(recon, frames, poses, seed=3, sampling=recon.sampling.updated(sample_steps=2), points=200, past=0))
    for a, b, c in zip(want, got, listed):
        assert a.shape == (200, 3)
        np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(a, c)
    # another seed gives other points: the seed reaches the sampler
    assert not np.array_equal(want[1], list(iter_survey(recon, frames[:2], poses[:2], seed=4, sampling=recon.sampling.updated(sample_steps=2),
                                                        points=200, past=0))[1])


def test_iter_survey_conditions_on_the_past_frames_as_the_dataset_harness_does(monkeypatch):
    """A context model's condition in the stream (frames and poses only) equals
    methods.model_inputs' on the dataset: the past frames moved by the odometry, cropped to the
    footprint and joined; the default is the checkpoint's past_frames."""
    from studyutils.recon import methods
    from studyutils.sim import dataset as dsm
    from studyutils.study.config import get_preset

    cfg = get_preset("quick")
    ds = dsm.build_dataset(cfg, "ur", progress=False)
    model = load_checkpoint(shipped_checkpoint("ur", "ours", "quick"), device="cpu")[0]
    k = 2
    seen = []
    monkeypatch.setattr(model, "reconstruct", lambda cond, prev, *a, **kw: seen.append((cond, prev)) or cond)
    frames = [ds.points[i].astype(np.float64) for i in range(5)]
    list(iter_survey(model, frames, ds.poses[:5], past=k))
    for i in range(5):
        cur, prev = methods.model_inputs(ds, i, cfg, past=k)
        np.testing.assert_allclose(seen[i][0], model.prepare(cur), atol=1e-9)
        np.testing.assert_allclose(seen[i][1], model.prepare(prev), atol=1e-9)
    assert len(seen[4][0]) > len(model.prepare(frames[4]))  # the past frames add returns
    seen.clear()
    list(iter_survey(model, frames[:3], ds.poses[:3]))  # default: the checkpoint's K
    want = methods.model_inputs(ds, 2, cfg, past=model.cfg.past_frames)[0]
    np.testing.assert_allclose(seen[2][0], model.prepare(want), atol=1e-9)


def test_survey_inputs_are_checked(recon):
    frames, poses = _survey(2, 60)
    with pytest.raises(ValueError, match=r"poses must be \(2, 4, 4\)"):
        reconstruct_survey(recon, frames, poses[:1])
    with pytest.raises(ValueError, match=r"pose 0 must be \(4, 4\)"):
        list(iter_survey(recon, frames, [np.eye(3), np.eye(3)], sampling=recon.sampling.updated(sample_steps=2)))
    with pytest.raises(ValueError, match="the poses end after 1"):
        list(iter_survey(recon, frames, poses[:1], sampling=recon.sampling.updated(sample_steps=2), points=50))
    with pytest.raises(ValueError, match="the frames end after 1"):
        list(iter_survey(recon, frames[:1], poses, sampling=recon.sampling.updated(sample_steps=2), points=50))
