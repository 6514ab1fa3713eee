"""Non-learned baselines of Table I: midpoint interpolation (Mid-I) and a sparse GP.

Each takes one frame (M, 3) in its sensor coordinates (already through the outlier gate, like
every method) and returns ``n_out`` = r x N points in the same coordinates.

* **Mid-I**: repeatedly add the midpoint between every point and its nearest neighbour (duplicates
  removed) until there are at least ``n_out`` points, then draw ``n_out`` of them. It fills every
  gap with a straight segment, which is what flattens boulders and steps (paper Fig. 4).
* **x_T**: the local diffusion's own starting point, the input replicated to ``n_out`` points
  plus N(0, sigma_T^2) noise with sigma_T = sqrt(1 - abar_T) ~ 1 m (eq. 2 at t = T). Not a
  method of the paper: the yardstick of how much the reverse process adds.
* **GP**: a sparse GP regression of depth z over (x, y) (gpytorch SGPR: an RBF kernel with
  ``InducingPointKernel``, M inducing points initialised on a random subset), hyper-parameters fit
  by Adam on the exact marginal likelihood of the SGPR model, predicted at ``n_out`` positions
  drawn uniformly over the frame's footprint (its convex hull in x, y). A frame of more than
  ``fit_points`` returns (the union of a frame and its past frames, up to 17,000) fits the
  hyper-parameters on ``fit_points`` of them drawn at random; the posterior conditions on every
  return. The fit's cost grows with the returns, and at these sizes a random 4,000 of one patch
  of seabed fix its length scale and noise as well as all of them (``scripts/bench_gp.py``,
  docs/decisions.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import Delaunay, cKDTree

from studyutils.recon.gate import spread
from studyutils.study.checks import as_cloud


def _frame(points) -> np.ndarray:
    return as_cloud(points, "the frame", min_points=3)


def mid_interpolation(points, n_out: int, rng: np.random.Generator) -> np.ndarray:
    """Mid-I: midpoints between nearest neighbours until ``n_out`` points; (n_out, 3)."""
    p = _frame(points)
    cloud = np.unique(p, axis=0)
    while len(cloud) < n_out:
        _, idx = cKDTree(cloud).query(cloud, k=2)
        mids = 0.5 * (cloud + cloud[idx[:, 1]])
        grown = np.unique(np.concatenate([cloud, mids]), axis=0)
        if len(grown) == len(cloud):  # nothing new (all points coincide): replicate
            break
        cloud = grown
    return cloud[rng.choice(len(cloud), size=n_out, replace=len(cloud) < n_out)]


def diffusion_start(points, n_out: int, rng: np.random.Generator, sigma_m: float = 1.0,
                    weighting: str = "area") -> np.ndarray:
    """x_T of the local diffusion: its start spread evenly over the input
    (:func:`studyutils.recon.gate.spread` with ``weighting``) plus N(0, sigma_m^2); (n_out, 3)."""
    return spread(_frame(points), n_out, weighting) + rng.normal(0.0, sigma_m, (n_out, 3))


def footprint_samples(points, n: int, rng: np.random.Generator) -> np.ndarray:
    """n positions (n, 2) uniform over the convex hull of the frame's (x, y)."""
    xy = _frame(points)[:, :2]
    hull = Delaunay(xy)
    lo, hi = xy.min(0), xy.max(0)
    out = []
    while sum(len(o) for o in out) < n:
        cand = rng.uniform(lo, hi, size=(2 * n, 2))
        out.append(cand[hull.find_simplex(cand) >= 0])
    return np.concatenate(out)[:n]


GP_FIT_POINTS = 4000
"""The most returns the GP's hyper-parameter fit uses (a random subset of larger frames; 0: all)."""


@dataclass(frozen=True)
class GPHyper:
    """The GP's fitted hyper-parameters in metres, so that they carry from one frame to the next
    (each frame is fit in its own normalised units): the constant mean (m, depth), the kernel's
    output scale (m^2), its length scale (m, in x, y) and the noise variance (m^2)."""

    mean_m: float
    outputscale_m2: float
    lengthscale_m: float
    noise_m2: float


def gp_reconstruction(points, n_out: int, rng: np.random.Generator, n_inducing: int = 200,
                      iterations: int = 60, lr: float = 0.1, fit_points: int = GP_FIT_POINTS,
                      start: GPHyper | None = None, with_hyper: bool = False):
    """GP baseline: sparse GP of z over (x, y), predicted over the footprint; (n_out, 3).
    ``fit_points``: the hyper-parameters are fit on at most that many of the returns (drawn
    from ``rng`` only when the frame has more; 0 = all); the prediction uses them all.
    ``start``: hyper-parameters the fit starts from (default gpytorch's initial values);
    ``with_hyper``: return ``(points, GPHyper)``, the fitted hyper-parameters with the points."""
    import gpytorch
    import torch

    p = _frame(points)
    xy = footprint_samples(p, n_out, rng)
    mx, sx = p[:, :2].mean(0), p[:, :2].std(0).max() or 1.0
    mz, sz = p[:, 2].mean(), p[:, 2].std() or 1.0
    train_x = torch.as_tensor((p[:, :2] - mx) / sx, dtype=torch.float64)
    train_y = torch.as_tensor((p[:, 2] - mz) / sz, dtype=torch.float64)
    inducing = train_x[torch.as_tensor(rng.choice(len(p), min(n_inducing, len(p)), replace=False))].clone()
    torch.manual_seed(int(rng.integers(2**31)))
    fit = slice(None)
    if fit_points and len(p) > fit_points:
        fit = torch.as_tensor(np.sort(rng.choice(len(p), fit_points, replace=False)))

    class SGPR(gpytorch.models.ExactGP):
        def __init__(self, x, y, likelihood):
            super().__init__(x, y, likelihood)
            self.mean = gpytorch.means.ConstantMean()
            base = gpytorch.kernels.ScaleKernel(gpytorch.kernels.RBFKernel())
            self.covar = gpytorch.kernels.InducingPointKernel(base, inducing_points=inducing, likelihood=likelihood)

        def forward(self, x):
            return gpytorch.distributions.MultivariateNormal(self.mean(x), self.covar(x))

    likelihood = gpytorch.likelihoods.GaussianLikelihood().double()
    model = SGPR(train_x[fit], train_y[fit], likelihood).double()
    scale = model.covar.base_kernel
    if start is not None:  # the frame's normalised units: x / sx, z / sz
        model.mean.constant = (start.mean_m - mz) / sz
        scale.outputscale = start.outputscale_m2 / sz**2
        scale.base_kernel.lengthscale = start.lengthscale_m / sx
        floor = float(likelihood.noise_covar.raw_noise_constraint.lower_bound)
        likelihood.noise = max(start.noise_m2 / sz**2, 1.01 * floor)
    model.train()
    likelihood.train()
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    mll = gpytorch.mlls.ExactMarginalLogLikelihood(likelihood, model)
    for _ in range(iterations):
        opt.zero_grad()
        loss = -mll(model(train_x[fit]), train_y[fit])
        loss.backward()
        opt.step()
    if isinstance(fit, torch.Tensor):  # the posterior conditions on every return
        model.set_train_data(train_x, train_y, strict=False)
    model.eval()
    likelihood.eval()
    with torch.no_grad(), gpytorch.settings.fast_pred_var(), gpytorch.settings.skip_posterior_variances():
        z = model(torch.as_tensor((xy - mx) / sx, dtype=torch.float64)).mean.numpy()
    out = np.column_stack([xy, z * sz + mz])
    if not with_hyper:
        return out
    with torch.no_grad():
        hyper = GPHyper(mean_m=float(model.mean.constant * sz + mz), outputscale_m2=float(scale.outputscale * sz**2),
                        lengthscale_m=float(scale.base_kernel.lengthscale * sx),
                        noise_m2=float(likelihood.noise * sz**2))
    return out, hyper


class OnlineGP:
    """The GP baseline on a stream of frames (the closed loop's pings, one after the other): the
    first frame is fit as :func:`gp_reconstruction` fits any frame (``iterations`` steps from
    gpytorch's initial values); every later one starts from the hyper-parameters of the frame
    before and runs ``warm_iterations`` steps. Call it as ``gp_reconstruction(points, n_out, rng)``.

    Not the study's GP: on the validation missions it made the GP's maps clearly worse at every
    warm length tried (``scripts/bench_online_gp.py``, docs/decisions.md, "The missions' GP fits
    every ping afresh"). It stays an option so that the measurement can be rerun."""

    def __init__(self, warm_iterations: int, iterations: int = 60):
        if int(warm_iterations) < 1:
            raise ValueError(f"warm_iterations must be >= 1, got {warm_iterations!r}")
        self.warm_iterations, self.iterations = int(warm_iterations), int(iterations)
        self.hyper: GPHyper | None = None

    def __call__(self, points, n_out: int, rng: np.random.Generator) -> np.ndarray:
        it = self.iterations if self.hyper is None else self.warm_iterations
        out, self.hyper = gp_reconstruction(points, n_out, rng, iterations=it, start=self.hyper, with_hyper=True)
        return out
