"""Latent-space diagnostics (pure numpy): effective rank and a held-out linear probe."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray


def effective_rank(z: ArrayLike) -> float:
    """Roy & Vetterli's effective rank: exp(entropy of the normalised singular values of centred z).

    z: (N, k). Between 1 (all variation along one direction) and k (isotropic); 0 for constant z.
    """
    x = np.asarray(z, dtype=np.float64)
    if x.ndim != 2:
        raise ValueError(f"effective_rank: z must be (N, k), got {x.shape}")
    s = np.linalg.svd(x - x.mean(axis=0), compute_uv=False)
    total = s.sum()
    if total <= 1e-12:
        return 0.0
    p = s[s > 0] / total
    return float(np.exp(-(p * np.log(p)).sum()))


def linear_probe_r2(
    features: ArrayLike, targets: ArrayLike, train_fraction: float = 0.8, ridge: float = 1e-3, seed: int = 0
) -> NDArray[np.float64]:
    """R^2 per target column of a ridge regression features -> targets, fit and scored on disjoint rows.

    features: (N, k), e.g. LAM posterior means; targets: (N, m), e.g. the true end-effector
    translation over the same transition. Rows are split at random (seeded) into train and test.
    """
    X = np.asarray(features, dtype=np.float64)
    Y = np.asarray(targets, dtype=np.float64)
    if Y.ndim == 1:
        Y = Y[:, None]
    if X.ndim != 2 or len(X) != len(Y):
        raise ValueError(f"linear_probe_r2: features (N, k) and targets (N, m) expected, got {X.shape}, {Y.shape}")
    order = np.random.default_rng(seed).permutation(len(X))
    n_train = round(train_fraction * len(X))
    if n_train < 2 or len(X) - n_train < 2:
        raise ValueError(f"linear_probe_r2: {len(X)} rows is too few for a train/test split")
    tr, te = order[:n_train], order[n_train:]
    mx, my = X[tr].mean(0), Y[tr].mean(0)
    Xc, Yc = X[tr] - mx, Y[tr] - my
    W = np.linalg.solve(Xc.T @ Xc + ridge * len(tr) * np.eye(X.shape[1]), Xc.T @ Yc)
    pred = (X[te] - mx) @ W + my
    ss_res = ((Y[te] - pred) ** 2).sum(0)
    ss_tot = ((Y[te] - Y[te].mean(0)) ** 2).sum(0)
    return 1.0 - ss_res / np.maximum(ss_tot, 1e-12)
