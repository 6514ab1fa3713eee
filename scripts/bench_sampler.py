"""Where the sampler's time goes, and what the speed-ups buy (CPU, one thread).

    .venv/bin/python scripts/bench_sampler.py profile            # ms per part: encoder, one step
    .venv/bin/python scripts/bench_sampler.py compare [--base REV] # old (git REV) vs new, interleaved
    .venv/bin/python scripts/bench_sampler.py bf16                 # autocast bf16 on the dense parts: time, CD
    .venv/bin/python scripts/bench_sampler.py onepass              # one pass alone vs the cond+uncond batch
    .venv/bin/python scripts/bench_sampler.py merge [--base REV]   # the merge with the measurements: old vs new
    .venv/bin/python scripts/bench_sampler.py candidates [--tag distilled] [--values 0,2,3,5]
                                                   # starts per added point: CD and ms on validation frames

Shipped checkpoint ``data/checkpoints/ur_ours_full.pt``, validation frames of the full preset.
Times are thread CPU time (``time.thread_time``) and wall, medians over interleaved repeats.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import importlib.util
import inspect
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from studyutils.recon import checkpoint, diffusion, metrics, model, pipeline, sparse, threads  # noqa: E402
from studyutils.sim import dataset as dsm  # noqa: E402
from studyutils.study import config  # noqa: E402

CKPT = ROOT / "data" / "checkpoints" / "ur_ours_full.pt"


def setup(n_frames=4):
    ds = dsm.build_dataset(config.preset_for(False, 0), "ur", progress=False)
    recon, mcfg, _ = checkpoint.load_checkpoint(str(CKPT))
    frames = []
    for i in ds.indices("val")[:n_frames]:
        i = int(i)
        frames.append((i, recon.prepare(ds.points[i].astype(float)), recon.prepare(ds.previous_in_frame(i).astype(float))))
    return ds, recon, frames


def gen(recon, c, p, seed=0, steps=None, guidance=None):
    return recon.generate(c, p, recon.sampling.updated(sample_steps=steps, guidance=guidance), torch.Generator().manual_seed(seed))


# ------------------------------------------------------------------------------ the profiler
class PartTimer:
    """Exclusive (own) thread-CPU and wall time per label of wrapped functions (nesting aware)."""

    def __init__(self):
        self.cpu, self.wall, self.calls, self.stack = {}, {}, {}, []
        self.patches = []
        self.kdtree = model.cKDTree

    def wrap(self, owner, name, label):
        orig = getattr(owner, name)

        @functools.wraps(orig)
        def inner(*a, **k):
            self.stack.append([label, time.thread_time(), time.perf_counter(), 0.0, 0.0])
            try:
                return orig(*a, **k)
            finally:
                self.pop()

        static = isinstance(inspect.getattr_static(owner, name), staticmethod)
        self.patches.append((owner, name, inspect.getattr_static(owner, name) if static else orig))
        setattr(owner, name, staticmethod(inner) if static else inner)

    def pop(self):
        lab, c0, w0, cc, cw = self.stack.pop()
        dc, dw = time.thread_time() - c0, time.perf_counter() - w0
        self.cpu[lab] = self.cpu.get(lab, 0.0) + dc - cc
        self.wall[lab] = self.wall.get(lab, 0.0) + dw - cw
        self.calls[lab] = self.calls.get(lab, 0) + 1
        if self.stack:
            self.stack[-1][3] += dc
            self.stack[-1][4] += dw

    def unwrap(self):
        for owner, name, orig in reversed(self.patches):
            setattr(owner, name, orig)
        model.cKDTree = self.kdtree
        self.patches = []

    def reset(self):
        self.cpu, self.wall, self.calls = {}, {}, {}


def instrument(recon) -> PartTimer:
    import diffusers
    import scipy.spatial
    import spconv.pytorch.conv as spconv_conv
    import spconv.pytorch.ops as spconv_ops

    net, tm = recon.net, PartTimer()
    tm.wrap(type(net), "forward", "step: other (cat, gather, indexing)")
    tm.wrap(type(net), "condition", "cond: other (subset, centres, cat)")
    tm.wrap(sparse, "voxelize", "voxelisation")
    tm.wrap(spconv_ops, "get_indice_pairs", "spconv index pairs")
    tm.wrap(spconv_conv.SparseConvolution, "forward", "sparse convs (gather/mm/scatter)")
    tm.wrap(sparse.BNReLU, "forward", "batch norm + relu")
    tm.wrap(model.AttentionStack, "forward", "attention")
    tm.wrap(model.Film, "forward", "film (dense linear)")
    tm.wrap(model.DiffusionNet, "_cond_for", "cond match: gather/offset")
    tm.wrap(model.DiffusionNet, "_match", "cond match: KD-tree query")
    tm.wrap(model.DiffusionNet, "_key_trees", "KD-tree build")
    tm.wrap(model.DiffusionNet, "_point_features", "point branch: kNN (cKDTree) + feats")
    class TimedTree(scipy.spatial.cKDTree):
        def query(self, *a, **k):
            parent = tm.stack[-1][0] if tm.stack else "?"
            lab = "  KD query: kNN of the point branch" if parent.startswith("point") else "  KD query: cond match"
            tm.stack.append([lab, time.thread_time(), time.perf_counter(), 0.0, 0.0])
            try:
                return super().query(*a, **k)
            finally:
                tm.pop()
    model.cKDTree = TimedTree
    tm.wrap(model, "cKDTree", "KD-tree build")
    tm.wrap(net.point, "forward", "point branch: MLP")
    tm.wrap(net.head, "forward", "head MLP")
    tm.wrap(net.time, "forward", "time MLP")
    tm.wrap(diffusion, "guided", "guidance combine")
    tm.wrap(diffusers.DPMSolverMultistepScheduler, "step", "solver update (diffusers)")
    return tm


def profile(recon, frames, reps=3):
    """Per part, ms thread CPU: one condition() (encoder etc.) and one solver step (mean of 10)."""
    tm = instrument(recon)
    steps = recon.cfg.sample_steps
    rows_c, rows_s = [], []
    try:
        for r in range(reps):
            for _, c, p in frames[:2]:
                tm.reset()
                gen(recon, c, p)
                cond = {k: v for k, v in tm.cpu.items()}
                rows_s.append(cond)
    finally:
        tm.unwrap()
    # condition parts were recorded inside condition(): separate them by running it alone
    tm = instrument(recon)
    try:
        for r in range(reps):
            for _, c, p in frames[:2]:
                cc, cb, pp, pb = recon._inputs([c, c], [p, p])
                x0 = pipeline._tensor(c)
                origin = sparse.grid_origin([x0 - 5.0, cc, pp], recon.cfg.voxel_m)
                tm.reset()
                recon.net.condition(cc, cb, pp, pb, 2, origin)
                rows_c.append(dict(tm.cpu))
    finally:
        tm.unwrap()
    labels = sorted({k for r in rows_s + rows_c for k in r})
    med = lambda rows, k: 1e3 * float(np.median([r.get(k, 0.0) for r in rows]))  # noqa: E731
    cond = {k: med(rows_c, k) for k in labels}
    # the step table: full generate minus one condition(), divided by the steps
    step = {k: (med(rows_s, k) - cond[k]) / steps for k in labels}
    return cond, step


def print_profile(cond, step):
    print(f"{'part':44s} {'condition() ms':>14s} {'per step ms':>12s}")
    for k in sorted(cond, key=lambda k: -step[k] - cond[k]):
        print(f"{k:44s} {cond[k]:14.2f} {step[k]:12.2f}")
    print(f"{'total':44s} {sum(cond.values()):14.2f} {sum(step.values()):12.2f}")


def encoder_call(recon, c, p):
    """What bench.bench_encoder times: voxelise X_i + X_{i-1}, the encoder, the temporal attention."""
    net, vox = recon.net, recon.cfg.voxel_m
    c, p = pipeline._tensor(c), pipeline._tensor(p)
    with torch.no_grad(), threads.single_thread():
        origin = sparse.grid_origin([c, p], vox)
        pts, bat = torch.cat([c, p]), torch.cat([torch.zeros(len(c)), torch.ones(len(p))]).long()
        levels = net.encoder(sparse.voxelize(pts, bat, 2, vox, origin).tensor())
        l4 = levels[4]
        cur = l4.indices[:, 0] == 0
        pos = sparse.level_centres(l4.indices, 4, vox, origin)
        net.temporal(l4.features[cur], pos[cur], l4.indices[cur, 0], l4.features[~cur], pos[~cur],
                     l4.indices[~cur, 0] - 1, 1)


def profile_encoder(recon, frames, reps=10):
    tm = instrument(recon)
    rows = []
    try:
        for r in range(reps):
            for _, c, p in frames[:2]:
                tm.reset()
                encoder_call(recon, c, p)
                rows.append(dict(tm.cpu))
    finally:
        tm.unwrap()
    labels = sorted({k for r in rows for k in r})
    out = {k: 1e3 * float(np.median([r.get(k, 0.0) for r in rows])) for k in labels}
    print("encoder call (bench.bench_encoder's work), ms thread CPU, median:")
    for k in sorted(out, key=lambda k: -out[k]):
        print(f"  {k:44s} {out[k]:8.2f}")
    print(f"  {'total':44s} {sum(out.values()):8.2f}")


# ------------------------------------------------------------------------------ old vs new
def load_old(rev: str):
    """studyutils.recon.model/sparse as of ``rev``, as separate modules (old_sparse, old_model)."""
    d = Path(tempfile.mkdtemp(prefix="oldrecon_"))
    src = {n: subprocess.run(["git", "show", f"{rev}:studyutils/recon/{n}.py"], cwd=ROOT, capture_output=True,
                             text=True, check=True).stdout for n in ("sparse", "model")}
    src["sparse"] = src["sparse"].replace("_patch_spconv_cpu_backward()\n", "", 1)
    src["model"] = src["model"].replace("from studyutils.recon import sparse", "import old_sparse as sparse")
    for n, s in src.items():
        (d / f"old_{n}.py").write_text(s)
    sys.path.insert(0, str(d))
    mods = {}
    for n in ("sparse", "model"):
        spec = importlib.util.spec_from_file_location(f"old_{n}", d / f"old_{n}.py")
        m = importlib.util.module_from_spec(spec)
        sys.modules[f"old_{n}"] = m
        spec.loader.exec_module(m)
        mods[n] = m
    return mods["model"]


def old_recon(recon, old_model):
    net = old_model.DiffusionNet(recon.cfg)
    net.load_state_dict(recon.net.state_dict())
    net.eval()
    return pipeline.Reconstructor(recon.cfg, recon.n, recon.r, net=net)


def timed(fn):
    c0, w0 = time.thread_time(), time.perf_counter()
    out = fn()
    return out, time.thread_time() - c0, time.perf_counter() - w0


def compare(recon, frames, rev, reps):
    old = old_recon(recon, load_old(rev))
    for _, c, p in frames[:2]:   # bit-identical?
        a, b = gen(old, c, p), gen(recon, c, p)
        print(f"bit-identical generate ({len(a)} points): {np.array_equal(a, b)}")
    res = {k: {"cpu": [], "wall": []} for k in ("sampler old", "sampler new", "encoder old", "encoder new")}
    for r in range(reps):
        for _, c, p in frames[:2]:
            for name, rc in (("old", old), ("new", recon)) if r % 2 == 0 else (("new", recon), ("old", old)):
                _, tc, tw = timed(lambda: gen(rc, c, p))
                res[f"sampler {name}"]["cpu"].append(tc)
                res[f"sampler {name}"]["wall"].append(tw)
                for _ in range(5):
                    _, tc, tw = timed(lambda: encoder_call(rc, c, p))
                    res[f"encoder {name}"]["cpu"].append(tc)
                    res[f"encoder {name}"]["wall"].append(tw)
    for part, unit, f in (("sampler", "s", 1.0), ("encoder", "ms", 1e3)):
        o, n = res[f"{part} old"], res[f"{part} new"]
        mc, mw = (lambda d, k: f * float(np.median(d[k])) for _ in (0, 1))  # noqa: E731
        print(f"{part}: cpu {mc(o, 'cpu'):.3f} -> {mc(n, 'cpu'):.3f} {unit} (x{mc(o, 'cpu') / mc(n, 'cpu'):.2f}); "
              f"wall {mw(o, 'wall'):.3f} -> {mw(n, 'wall'):.3f} {unit} (x{mw(o, 'wall') / mw(n, 'wall'):.2f}); "
              f"n = {len(o['cpu'])}")


# ------------------------------------------------------------------------------ bf16, one pass
@contextlib.contextmanager
def bf16_dense(net):
    """torch.autocast(cpu, bf16) around the attention, the Film/time/head MLPs and the point branch."""
    mods = [net.temporal, net.spatial, net.head, net.time, net.point, *net.enc_film, *net.dec_film]
    saved = []
    for m in mods:
        if m is None:
            continue
        orig = m.forward

        def fwd(*a, _orig=orig, **k):
            with torch.autocast(device_type="cpu", dtype=torch.bfloat16):
                out = _orig(*a, **k)
            if isinstance(out, torch.Tensor):
                return out.float()
            return out.replace_feature(out.features.float())
        m.forward = fwd
        saved.append(m)
    try:
        yield
    finally:
        for m in saved:
            del m.forward


def spconv_bf16_check():
    """Does spconv's CPU build run a SubMConv3d on bf16 features?"""
    import spconv.pytorch as spc
    conv = spc.SubMConv3d(4, 4, 3, bias=False).to(torch.bfloat16)
    idx = torch.tensor([[0, 1, 1, 1], [0, 1, 2, 1]], dtype=torch.int32)
    x = spc.SparseConvTensor(torch.randn(2, 4, dtype=torch.bfloat16), idx, [4, 4, 4], 1)
    try:
        with torch.no_grad(), threads.single_thread():
            conv(x)
        return "runs"
    except Exception as e:  # noqa: BLE001
        return f"fails: {type(e).__name__}: {str(e).splitlines()[0][:120]}"


def bf16(ds, recon, frames, reps):
    print(f"spconv SubMConv3d on bf16 features (CPU): {spconv_bf16_check()}")
    cd = {"fp32": [], "bf16": []}
    times = {"fp32": {"cpu": [], "wall": []}, "bf16": {"cpu": [], "wall": []}}
    for i, c, p in frames:
        a = gen(recon, c, p)
        with bf16_dense(recon.net):
            b = gen(recon, c, p)
        gt = np.asarray(ds.gt[i], float)
        cd["fp32"].append(metrics.chamfer_distance(a, gt))
        cd["bf16"].append(metrics.chamfer_distance(b, gt))
        print(f"frame {i}: CD fp32 {cd['fp32'][-1]:.4f}  bf16 {cd['bf16'][-1]:.4f}  "
              f"max |diff| {np.abs(a - b).max():.3f} m")
    for r in range(reps):
        for _, c, p in frames[:2]:
            for mode in (("fp32", "bf16") if r % 2 == 0 else ("bf16", "fp32")):
                ctx = bf16_dense(recon.net) if mode == "bf16" else contextlib.nullcontext()
                with ctx:
                    _, tc, tw = timed(lambda: gen(recon, c, p))
                times[mode]["cpu"].append(tc)
                times[mode]["wall"].append(tw)
    for m in ("fp32", "bf16"):
        print(f"{m}: CD mean {np.mean(cd[m]):.4f} m; sampler cpu {np.median(times[m]['cpu']):.3f} s, "
              f"wall {np.median(times[m]['wall']):.3f} s")


def onepass(recon, frames, reps):
    """A step's network call with the batched (cond, uncond) pair vs the cond pass alone."""
    cfg, m = recon.cfg, recon.m
    out = {"pair": {"cpu": [], "wall": []}, "one": {"cpu": [], "wall": []}}
    for r in range(reps):
        for _, c, p in frames[:2]:
            for mode in (("pair", "one") if r % 2 == 0 else ("one", "pair")):
                b = 2 if mode == "pair" else 1
                cc, cb, pp, pb = recon._inputs([c] * b, [p] * b)
                x = pipeline._tensor(pipeline.spread(c, m, cfg.start))
                x = x + 0.3 * torch.randn(x.shape, generator=torch.Generator().manual_seed(r))
                origin = sparse.grid_origin([x - 5.0, cc, pp], cfg.voxel_m)
                st = recon.net.condition(cc, cb, pp, pb, b, origin)
                xb = torch.repeat_interleave(torch.arange(b), m)
                t = torch.full((b,), 500, dtype=torch.long)
                drop = torch.tensor([False, True][:b])
                with torch.no_grad():
                    _, tc, tw = timed(lambda: recon.net(x.repeat(b, 1), xb, cc, cb, pp, pb, t, drop,
                                                        origin=origin, cond_state=st))
                out[mode]["cpu"].append(tc)
                out[mode]["wall"].append(tw)
    mp, mo = (1e3 * float(np.median(out[k]["cpu"])) for k in ("pair", "one"))
    wp, wo = (1e3 * float(np.median(out[k]["wall"])) for k in ("pair", "one"))
    print(f"one network call (t = 500): batched pair cpu {mp:.1f} ms (wall {wp:.1f}); cond pass alone cpu "
          f"{mo:.1f} ms (wall {wo:.1f}); ratio pair/one {mp / mo:.2f}")
    print(f"two passes on two cores would take ~max(one, one) = {mo:.1f} ms per step instead of {mp:.1f} "
          f"(x{mp / mo:.2f}), if the second core were free")


def merge(recon, frames, rev, reps):
    """``gate.keep_measured`` of git ``rev`` against today's on the sampler's own output (one step,
    w = 1, every validation frame of :func:`setup`): equal outputs, and the time of each, interleaved."""
    d = Path(tempfile.mkdtemp(prefix="oldgate_"))
    (d / "old_gate.py").write_text(subprocess.run(["git", "show", f"{rev}:studyutils/recon/gate.py"], cwd=ROOT,
                                                  capture_output=True, text=True, check=True).stdout)
    spec = importlib.util.spec_from_file_location("old_gate", d / "old_gate.py")
    old = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(old)
    from studyutils.recon import gate

    cfg, times = recon.cfg, {"old": [], "new": []}
    for r in range(reps):
        for _, c, p in frames:
            out = gen(recon, c, p, steps=1, guidance=1.0)
            args = (c, out, recon.m)
            kw = dict(rule=cfg.merge, surface_k=cfg.surface_k, surface_weight=cfg.surface_weight)
            res = {}
            for name in (("old", "new") if r % 2 == 0 else ("new", "old")):
                mod = old if name == "old" else gate
                res[name], tc, _ = timed(lambda: mod.keep_measured(*args, **kw))
                times[name].append(tc)
            if r == 0:
                print(f"{len(c)} measured, {len(out)} generated: equal output {np.array_equal(res['old'], res['new'])}")
    o, n = 1e3 * np.median(times["old"]), 1e3 * np.median(times["new"])
    print(f"keep_measured: cpu {o:.1f} -> {n:.1f} ms (x{o / n:.1f}); n = {len(times['old'])}")


def candidates(tag: str, values: list[float], reps: int):
    """The starts the sampler runs (``SamplingConfig.candidates``: that many times the points the
    merge adds), on every validation frame of both sets, at the checkpoint ``tag``'s own sampler
    otherwise: mean CD, its paired difference from every start (c = 0) with a 90 % bootstrap
    interval, relative to c = 0's mean, and the median time of a frame (one thread; ``reps``
    timed passes of the first 4 frames)."""
    from studyutils.recon import methods
    from studyutils.study import seeding, stats

    cfg = config.preset_for(False, 0)
    for fam in ("ur", "rm"):
        ds = dsm.build_dataset(cfg, fam, progress=False)
        recon, _, _ = checkpoint.load_checkpoint(checkpoint.shipped_checkpoint(fam, "ours", cfg.preset, tag))
        frames = []
        for i in ds.indices("val"):
            f, p = methods.model_inputs(ds, int(i), cfg, past=recon.cfg.past_frames)
            frames.append((int(i), recon.prepare(f), recon.prepare(p)))
        base = recon.sampling
        cds, ms, starts = {}, {}, {}
        for c in values:
            s = base.updated(candidates=float(c))
            run = lambda c_, p_, i: recon.reconstruct(c_, p_, s, torch.Generator().manual_seed(i))  # noqa: E731
            cds[c] = [metrics.chamfer_distance(run(cc, pp, i), ds.gt[i]) for i, cc, pp in frames]
            starts[c] = float(np.mean([s.starts(len(cc), recon.m) for _, cc, _ in frames]))
            ms[c] = 1e3 * float(np.median([timed(lambda: run(cc, pp, i))[1] for _ in range(reps)
                                           for i, cc, pp in frames[:4]]))
        ref = np.asarray(cds[values[0]])
        rng = seeding.stream(0, "bench_sampler/candidates")
        print(f"{fam}: {len(frames)} validation frames, {recon.m} points out, {base.words()} (candidates "
              f"{values[0]:g} = the reference)")
        for c in values:
            diff, lo, hi = stats.paired_bootstrap(cds[c], ref, rng, 2000)
            mean = float(ref.mean())
            print(f"  candidates {c:>4g}: {starts[c]:8.0f} starts, CD {np.mean(cds[c]):.4f} m, "
                  f"{100 * diff / mean:+.2f} % [{100 * lo / mean:+.2f}, {100 * hi / mean:+.2f}], {ms[c]:.0f} ms thread CPU")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("what", choices=["profile", "compare", "bf16", "onepass", "merge", "candidates"])
    ap.add_argument("--base", default="HEAD", help="git revision of the old model.py/sparse.py (compare) or gate.py (merge)")
    ap.add_argument("--reps", type=int, default=4)
    ap.add_argument("--tag", default="distilled", help="candidates: the checkpoint tag")
    ap.add_argument("--values", default="0,1.5,2,3,5", help="candidates: the values, the reference first")
    a = ap.parse_args()
    torch.set_num_threads(1)
    if a.what == "candidates":
        return candidates(a.tag, [float(v) for v in a.values.split(",")], max(1, a.reps // 2))
    ds, recon, frames = setup(4)
    recon.net.eval()
    if a.what == "profile":
        profile_encoder(recon, frames)
        print_profile(*profile(recon, frames, reps=max(1, a.reps // 2)))
    elif a.what == "compare":
        compare(recon, frames, a.base, a.reps)
    elif a.what == "bf16":
        bf16(ds, recon, frames, a.reps)
    elif a.what == "merge":
        merge(recon, frames, a.base, a.reps)
    else:
        onepass(recon, frames, a.reps)


if __name__ == "__main__":
    main()
