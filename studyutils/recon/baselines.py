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
  drawn uniformly over the frame's footprint (its convex hull in x, y).
"""

from __future__ import annotations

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


def gp_reconstruction(points, n_out: int, rng: np.random.Generator, n_inducing: int = 200,
                      iterations: int = 60, lr: float = 0.1) -> np.ndarray:
    """GP baseline: sparse GP of z over (x, y), predicted over the footprint; (n_out, 3)."""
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

    class SGPR(gpytorch.models.ExactGP):
        def __init__(self, x, y, likelihood):
            super().__init__(x, y, likelihood)
            self.mean = gpytorch.means.ConstantMean()
            base = gpytorch.kernels.ScaleKernel(gpytorch.kernels.RBFKernel())
            self.covar = gpytorch.kernels.InducingPointKernel(base, inducing_points=inducing, likelihood=likelihood)

        def forward(self, x):
            return gpytorch.distributions.MultivariateNormal(self.mean(x), self.covar(x))

    likelihood = gpytorch.likelihoods.GaussianLikelihood().double()
    model = SGPR(train_x, train_y, likelihood).double()
    model.train()
    likelihood.train()
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    mll = gpytorch.mlls.ExactMarginalLogLikelihood(likelihood, model)
    for _ in range(iterations):
        opt.zero_grad()
        loss = -mll(model(train_x), train_y)
        loss.backward()
        opt.step()
    model.eval()
    likelihood.eval()
    with torch.no_grad(), gpytorch.settings.fast_pred_var(), gpytorch.settings.skip_posterior_variances():
        z = model(torch.as_tensor((xy - mx) / sx, dtype=torch.float64)).mean.numpy()
    return np.column_stack([xy, z * sz + mz])
