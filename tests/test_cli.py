"""The command line: reconstruct with a shipped checkpoint, and its clear errors."""

import numpy as np
import pytest

from studyutils import cli
from studyutils.recon.train import shipped_checkpoint

CKPT = shipped_checkpoint("ur", "ours", "quick")


def _frames(rng, f=2, m=150):
    pts, ids, poses = [], [], []
    for i in range(f):
        xy = rng.uniform(-15, 15, (m, 2))
        pts.append(np.column_stack([xy, 40 + np.sin(xy[:, 0] / 5)]))
        ids.append(np.full(m, i))
        pose = np.eye(4)
        pose[0, 3] = 1.7 * i
        poses.append(pose)
    return np.concatenate(pts), np.concatenate(ids), np.stack(poses)


@pytest.mark.skipif(not CKPT.is_file(), reason="the quick checkpoint is not shipped")
def test_reconstruct_npz_and_ply(tmp_path, capsys):
    rng = np.random.default_rng(0)
    points, frame, poses = _frames(rng)
    src = tmp_path / "in.npz"
    np.savez(src, points=points, frame=frame, poses=poses)
    out = tmp_path / "out.npz"
    assert cli.main(["reconstruct", "--checkpoint", str(CKPT), "--input", str(src), "--output", str(out),
                     "--steps", "2"]) == 0
    with np.load(out) as f:
        assert f["points"].shape[1] == 3 and np.isfinite(f["points"]).all()
        assert set(np.unique(f["frame"])) == {0, 1}
    printed = capsys.readouterr().out
    assert "reconstructing 2 frame(s)" in printed and "wrote" in printed
    import open3d as o3d

    sized = tmp_path / "sized.npz"           # the output size is a parameter, whatever the input size
    assert cli.main(["reconstruct", "--checkpoint", str(CKPT), "--input", str(src), "--output", str(sized),
                     "--steps", "2", "--points", "777"]) == 0
    with np.load(sized) as f:
        assert np.bincount(f["frame"]).tolist() == [777, 777]
    with pytest.raises(SystemExit, match="--points"):
        cli.main(["reconstruct", "--checkpoint", str(CKPT), "--input", str(src), "--output", str(sized),
                  "--points", "0"])
    ply = tmp_path / "one.ply"
    o3d.io.write_point_cloud(str(ply), o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points[frame == 0])))
    assert cli.main(["reconstruct", "--checkpoint", str(CKPT), "--input", str(ply), "--output",
                     str(tmp_path / "o.ply"), "--steps", "2"]) == 0


@pytest.mark.skipif(not CKPT.is_file(), reason="the quick checkpoint is not shipped")
def test_reconstruct_refuses_bad_input(tmp_path):
    rng = np.random.default_rng(1)
    points, frame, poses = _frames(rng)
    cases = {
        "nan": dict(points=np.where(np.arange(len(points))[:, None] == 3, np.nan, points), frame=frame, poses=poses),
        "shape": dict(points=points[:, :2], frame=frame, poses=poses),
        "empty_frame": dict(points=points, frame=np.zeros_like(frame), poses=poses),
        "missing": dict(points=points, frame=frame),
    }
    messages = {"nan": "NaN", "shape": r"\(M, 3\)", "empty_frame": "hold no point", "missing": "lacks"}
    for name, arrays in cases.items():
        src = tmp_path / f"{name}.npz"
        np.savez(src, **arrays)
        with pytest.raises(SystemExit, match=messages[name]):
            cli.main(["reconstruct", "--checkpoint", str(CKPT), "--input", str(src), "--output", str(tmp_path / "x.npz")])
    with pytest.raises(SystemExit, match="does not exist"):
        cli.main(["reconstruct", "--checkpoint", str(CKPT), "--input", str(tmp_path / "nope.npz"), "--output", "x.npz"])
    with pytest.raises(FileNotFoundError, match="no checkpoint"):
        cli.main(["reconstruct", "--checkpoint", str(tmp_path / "none.pt"), "--input", "a", "--output", "b"])


def test_train_with_overrides_needs_a_tag():
    with pytest.raises(SystemExit, match="--tag"):
        cli.main(["train", "--dataset", "ur", "--variant", "ours", "--preset", "quick", "--set", "model.voxel_m=2"])
    with pytest.raises(SystemExit, match="not to gradpu"):
        cli.main(["train", "--dataset", "ur", "--variant", "gradpu", "--preset", "quick", "--set", "model.voxel_m=2",
                  "--tag", "v2"])
