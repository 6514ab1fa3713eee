"""The command line: reconstruct with a shipped checkpoint (npz, PLY and the real sonar formats),
and one clear line with status 2 for every error a user can cause, from every subcommand."""

import os
import shutil

import numpy as np
import pytest

from studyutils import cli
from studyutils.recon.checkpoint import shipped_checkpoint

CKPT = shipped_checkpoint("ur", "ours", "quick")
GRADPU = shipped_checkpoint("ur", "gradpu", "quick")
needs_ckpt = pytest.mark.skipif(not CKPT.is_file(), reason="the quick checkpoint is not shipped")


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


def _real(name):
    from studyutils.io import registry

    try:
        return registry.fetch(name)
    except registry.DataError as err:
        pytest.skip(f"real data file not available: {err}")


def _refused(capsys, argv, match, folder=None):
    """Run ``argv``; it must exit 2 with one ``error:`` line matching ``match``, no traceback, and
    leave no new file in ``folder``."""
    before = set(os.listdir(folder)) if folder is not None else None
    capsys.readouterr()
    rc = cli.main(argv)
    err = capsys.readouterr().err.strip()
    assert rc == 2, (argv, rc, err)
    assert err.startswith("error: ") and "\n" not in err and "Traceback" not in err, err
    assert match.lower() in err.lower(), (match, err)
    if folder is not None:
        assert set(os.listdir(folder)) == before, "a refused command left a file behind"
    return err


@needs_ckpt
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
        np.testing.assert_array_equal(f["poses"], poses)
        assert str(f["coordinates"]) == "frame"
    printed = capsys.readouterr().out
    assert "reconstructing 2 frame(s)" in printed and "wrote" in printed
    import open3d as o3d

    sized = tmp_path / "sized.npz"           # the output size is a parameter, whatever the input size
    assert cli.main(["reconstruct", "--checkpoint", str(CKPT), "--input", str(src), "--output", str(sized),
                     "--steps", "2", "--points", "777"]) == 0
    with np.load(sized) as f:
        assert np.bincount(f["frame"]).tolist() == [777, 777]
    ply = tmp_path / "one.ply"
    o3d.io.write_point_cloud(str(ply), o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points[frame == 0])))
    assert cli.main(["reconstruct", "--checkpoint", str(CKPT), "--input", str(ply), "--output",
                     str(tmp_path / "o.ply"), "--steps", "2"]) == 0
    renamed = tmp_path / "cloud.dat"         # recognised by content, not by suffix
    shutil.copy(ply, renamed)
    assert cli.main(["reconstruct", "--checkpoint", str(CKPT), "--input", str(renamed), "--output",
                     str(tmp_path / "o2.npz"), "--steps", "2"]) == 0


@pytest.mark.slow
@needs_ckpt
def test_workers_give_the_same_output(tmp_path):
    rng = np.random.default_rng(3)
    points, frame, poses = _frames(rng, f=3)
    src = tmp_path / "in.npz"
    np.savez(src, points=points, frame=frame, poses=poses)
    outs = []
    for k in (1, 2):
        dest = tmp_path / f"out{k}.npz"
        assert cli.main(["reconstruct", "--checkpoint", str(CKPT), "--input", str(src), "--output", str(dest),
                         "--steps", "2", "--workers", str(k)]) == 0
        with np.load(dest) as f:
            outs.append((f["points"].copy(), f["frame"].copy()))
    np.testing.assert_array_equal(outs[0][0], outs[1][0])
    np.testing.assert_array_equal(outs[0][1], outs[1][1])


@needs_ckpt
@pytest.mark.parametrize("name", ["r2sonic_xtf", "noaa_em302_gsf", "belgica_em2040_all"])
def test_reconstruct_real_sonar_files(name, tmp_path, capsys):
    src = _real(name)
    dest = tmp_path / "survey.npz"
    assert cli.main(["reconstruct", "--checkpoint", str(CKPT), "--input", str(src), "--output", str(dest),
                     "--steps", "2", "--max-frames", "2", "--points", "500", "--pings-per-frame", "2"]) == 0
    with np.load(dest) as f:
        assert f["points"].shape == (1000, 3) and np.isfinite(f["points"]).all()
        assert f["poses"].shape == (2, 4, 4) and np.isfinite(f["time_s"]).all()
        assert str(f["coordinates"]) == "world"
        # world points lie near the frame origins (north-east-down metres of the survey)
        origin = f["poses"][:, :3, 3]
        d = np.linalg.norm(f["points"][f["frame"] == 0][:, :2] - origin[0, :2], axis=1)
        assert np.median(d) < 2000.0
    assert "swath" in capsys.readouterr().out


@pytest.fixture()
def bad_files(tmp_path):
    rng = np.random.default_rng(1)
    points, frame, poses = _frames(rng)
    files = {}
    for name, arrays in {
        "empty": dict(points=np.zeros((0, 3)), frame=np.zeros(0, int), poses=np.eye(4)[None]),
        "nan": dict(points=np.where(np.arange(len(points))[:, None] == 3, np.nan, points), frame=frame, poses=poses),
        "shape": dict(points=points[:, :2], frame=frame, poses=poses),
        "empty_frame": dict(points=points, frame=np.zeros_like(frame), poses=poses),
        "missing": dict(points=points, frame=frame),
        "pickled": dict(points=np.array([object()] * 3, dtype=object), frame=frame, poses=poses),
    }.items():
        files[name] = tmp_path / f"{name}.npz"
        np.savez(files[name], **arrays)
    files["text"] = tmp_path / "notes.npz"
    files["text"].write_text("these are not points\n")
    files["good"] = tmp_path / "good.npz"
    np.savez(files["good"], points=points, frame=frame, poses=poses)
    if CKPT.is_file():
        files["truncated"] = tmp_path / "truncated.pt"
        files["truncated"].write_bytes(CKPT.read_bytes()[:5000])
    files["folder"] = tmp_path / "a_folder"
    files["folder"].mkdir()
    return files


BAD_RECONSTRUCT = [  # (case, input key, checkpoint: "ours" | "gradpu" | file key | "none", output, extra, message)
    ("no points", "empty", "ours", "x.npz", [], "empty"),
    ("NaN points", "nan", "ours", "x.npz", [], "NaN"),
    ("wrong shape", "shape", "ours", "x.npz", [], "(M, 3)"),
    ("a frame without points", "empty_frame", "ours", "x.npz", [], "hold no point"),
    ("npz without poses", "missing", "ours", "x.npz", [], "lacks"),
    ("pickled object array", "pickled", "ours", "x.npz", [], "pickle"),
    ("not a point file", "text", "ours", "x.npz", [], "notes.npz"),
    ("input is a folder", "folder", "ours", "x.npz", [], "folder"),
    ("input does not exist", None, "ours", "x.npz", [], "does not exist"),
    ("checkpoint does not exist", "good", "none", "x.npz", [], "no checkpoint"),
    ("truncated checkpoint", "good", "truncated", "x.npz", [], "not a readable checkpoint"),
    ("Grad-PU checkpoint", "good", "gradpu", "x.npz", [], "gradpu"),
    ("output folder missing", "good", "ours", "no/such/dir/x.npz", [], "does not exist"),
    ("output suffix", "good", "ours", "x.txt", [], "suffix"),
    ("--points 0", "good", "ours", "x.npz", ["--points", "0"], "--points"),
    ("--workers 0", "good", "ours", "x.npz", ["--workers", "0"], "--workers"),
    ("--pings-per-frame 0", "good", "ours", "x.npz", ["--pings-per-frame", "0"], "pings per frame"),
    ("--scale -1", "good", "ours", "x.npz", ["--scale", "-1"], "scale"),
    ("--max-frames 0", "good", "ours", "x.npz", ["--max-frames", "0"], "max frames"),
    ("--samples 0", "good", "ours", "x.npz", ["--samples", "0"], "--samples"),
]


@needs_ckpt
@pytest.mark.parametrize("case,inp,ckpt,out,extra,match", BAD_RECONSTRUCT, ids=[c[0] for c in BAD_RECONSTRUCT])
def test_reconstruct_refuses_bad_input(case, inp, ckpt, out, extra, match, bad_files, tmp_path, capsys):
    if ckpt == "gradpu" and not GRADPU.is_file():
        pytest.skip("no quick Grad-PU checkpoint")
    ckpt_path = {"ours": CKPT, "gradpu": GRADPU, "none": tmp_path / "none.pt"}.get(ckpt) or bad_files.get(ckpt)
    src = bad_files[inp] if inp else tmp_path / "nope.npz"
    _refused(capsys, ["reconstruct", "--checkpoint", str(ckpt_path), "--input", str(src),
                      "--output", str(tmp_path / out), "--steps", "2", *extra], match, folder=tmp_path)


BAD_MAP = [  # (case, input key, checkpoint: "ours" | "gradpu" | file key | "none" | "missing" | None (not given),
    #          output, extra, message)
    ("no checkpoint given", "good", None, "m.nc", [], "needs --checkpoint"),
    ("checkpoint does not exist", "good", "missing", "m.nc", [], "no checkpoint"),
    ("truncated checkpoint", "good", "truncated", "m.nc", [], "not a readable checkpoint"),
    ("Grad-PU checkpoint", "good", "gradpu", "m.nc", [], "gradpu"),
    ("NaN points", "nan", "ours", "m.nc", [], "NaN"),
    ("no points", "empty", "none", "m.nc", [], "empty"),
    ("not a point file", "text", "none", "m.nc", [], "notes.npz"),
    ("input does not exist", None, "none", "m.nc", [], "does not exist"),
    ("input is a folder", "folder", "ours", "m.nc", [], "folder"),
    ("output suffix", "good", "ours", "m.npz", [], "suffix"),
    ("output folder missing", "good", "ours", "no/such/dir/m.nc", [], "does not exist"),
    ("cloud suffix", "good", "ours", "m.nc", ["--cloud", "c.txt"], "suffix"),
    ("cloud folder missing", "good", "ours", "m.nc", ["--cloud", "no/such/c.ply"], "does not exist"),
    ("--samples with a raw map", "good", "none", "m.nc", ["--samples", "2"], "diffusion checkpoint"),
    ("--samples 0", "good", "ours", "m.nc", ["--samples", "0"], "--samples"),
    ("--points 0", "good", "ours", "m.nc", ["--points", "0"], "--points"),
    ("--workers 0", "good", "ours", "m.nc", ["--workers", "0"], "--workers"),
    ("--resolution 0", "good", "none", "m.nc", ["--resolution", "0"], "--resolution"),
    ("--resolution nan", "good", "none", "m.nc", ["--resolution", "nan"], "--resolution"),
    ("--margin -1", "good", "none", "m.nc", ["--margin", "-1"], "--margin"),
    ("--max-frames 0", "good", "none", "m.nc", ["--max-frames", "0"], "max frames"),
    ("--pings-per-frame 0", "good", "none", "m.nc", ["--pings-per-frame", "0"], "pings per frame"),
    ("a tile too large", "good", "none", "m.nc", ["--resolution", "0.001"], "coarser --resolution"),
]


@needs_ckpt
@pytest.mark.parametrize("case,inp,ckpt,out,extra,match", BAD_MAP, ids=[c[0] for c in BAD_MAP])
def test_map_refuses_bad_input(case, inp, ckpt, out, extra, match, bad_files, tmp_path, capsys):
    if ckpt == "gradpu" and not GRADPU.is_file():
        pytest.skip("no quick Grad-PU checkpoint")
    ckpt_path = {"ours": CKPT, "gradpu": GRADPU, "none": "none", "missing": tmp_path / "none.pt"}.get(ckpt)
    if ckpt_path is None and ckpt is not None:
        ckpt_path = bad_files[ckpt]
    src = bad_files[inp] if inp else tmp_path / "nope.npz"
    extra = [str(tmp_path / e) if e.startswith(("c.", "no/")) else e for e in extra]
    argv = ["map", "--input", str(src), "--output", str(tmp_path / out), "--steps", "2", *extra]
    _refused(capsys, argv + (["--checkpoint", str(ckpt_path)] if ckpt is not None else []), match, folder=tmp_path)


@pytest.mark.slow
@needs_ckpt
def test_reconstruct_samples_keep_the_points_and_write_the_variance(tmp_path):
    rng = np.random.default_rng(4)
    points, frame, poses = _frames(rng, f=3)
    src = tmp_path / "in.npz"
    np.savez(src, points=points, frame=frame, poses=poses)
    base = ["reconstruct", "--checkpoint", str(CKPT), "--input", str(src), "--steps", "2", "--points", "300"]
    assert cli.main([*base, "--output", str(tmp_path / "one.npz")]) == 0
    assert cli.main([*base, "--output", str(tmp_path / "three.npz"), "--samples", "3"]) == 0
    assert cli.main([*base, "--output", str(tmp_path / "three_w2.npz"), "--samples", "3", "--workers", "2"]) == 0
    with np.load(tmp_path / "one.npz") as one, np.load(tmp_path / "three.npz") as three:
        assert "variance" not in one.files  # the default output is unchanged
        np.testing.assert_array_equal(one["points"], three["points"])
        np.testing.assert_array_equal(one["frame"], three["frame"])
        var = three["variance"]
        assert var.shape == (900,) and np.isfinite(var).all() and (var >= 0).all()
        assert 0 < (var > 0).sum() < len(var)  # the kept measured points have no spread, the generated ones do
        with np.load(tmp_path / "three_w2.npz") as w2:
            np.testing.assert_array_equal(var, w2["variance"])
    ply = tmp_path / "three.ply"
    assert cli.main([*base, "--output", str(ply), "--samples", "3"]) == 0
    import open3d as o3d

    cloud = o3d.t.io.read_point_cloud(str(ply))
    np.testing.assert_allclose(cloud.point["variance"].numpy()[:, 0], var, rtol=1e-6)


@needs_ckpt
def test_debug_shows_the_traceback(bad_files, tmp_path):
    with pytest.raises(ValueError, match="NaN"):
        cli.main(["reconstruct", "--debug", "--checkpoint", str(CKPT), "--input", str(bad_files["nan"]),
                  "--output", str(tmp_path / "x.npz")])


BAD_OTHER = [  # every other subcommand: (case, argv, message)
    ("train: --set without --tag", ["train", "--dataset", "ur", "--variant", "ours", "--preset", "quick",
                                    "--set", "model.voxel_m=2"], "--tag"),
    ("train: --init without --tag", ["train", "--dataset", "rm", "--variant", "ours", "--preset", "quick",
                                     "--init", "data/checkpoints/ur_ours_quick.pt"], "--tag"),
    ("train: --init of a missing file", ["train", "--dataset", "rm", "--variant", "ours", "--preset", "quick",
                                         "--init", "nope.pt", "--tag", "x"], "no checkpoint"),
    ("train: --set on gradpu", ["train", "--dataset", "ur", "--variant", "gradpu", "--preset", "quick",
                                "--set", "model.voxel_m=2", "--tag", "x"], "not to gradpu"),
    ("train: unknown preset", ["train", "--dataset", "ur", "--variant", "ours", "--preset", "huge"], "huge"),
    ("train: unknown field", ["train", "--dataset", "ur", "--variant", "ours", "--preset", "quick",
                              "--set", "model.nope=1", "--tag", "x"], "nope"),
    ("train: patience 0", ["train", "--dataset", "ur", "--variant", "ours", "--preset", "quick", "--patience", "0"],
     "--patience"),
    ("validate: unknown preset", ["validate", "--dataset", "ur", "--preset", "huge"], "huge"),
    ("validate: no checkpoint", ["validate", "--dataset", "rm", "--variant", "ours_s", "--preset", "paper"],
     "no checkpoint"),
    ("notebooks: unknown name", ["notebooks", "fig99_nothing", "--quick"], "unknown notebook"),
    ("claims: missing folder", ["claims", "--figures", "/nonexistent/figures"], "does not exist"),
]


@pytest.mark.parametrize("case,argv,match", BAD_OTHER, ids=[c[0] for c in BAD_OTHER])
def test_other_commands_refuse_bad_input(case, argv, match, capsys):
    _refused(capsys, argv, match)
