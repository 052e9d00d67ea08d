"""Numpy reference of the Probabilistic Occupancy Map (Fleuret, Berclaz, Lengagne, Fua, PAMI 2008,
§4): the mean-field fixed point of the cells' occupancy given each view's foreground.

Written from the paper's equations over whole images, one cell at a time: the synthetic image of
the current occupancy with cell k forced present or absent is built explicitly, its leave-one-out
product from prefix and suffix products (no division, no integral images, no logarithms), and the
distance to the foreground summed pixel by pixel. The kernel (``kernels/pom.cl``) reaches the same
numbers by integral images of the log-absence; this is the answer it is checked against.
"""

from __future__ import annotations

import numpy as np


def cell_regions(strips: np.ndarray, height: int, width: int) -> np.ndarray:
    """(M, K, H, W) bool: the union of each cell's strips, ``strips`` (M, K, S, 4) x0, y0, x1, y1
    (exclusive ends, clipped to the image here)."""
    M, K = strips.shape[:2]
    out = np.zeros((M, K, height, width), bool)
    for c in range(M):
        for k in range(K):
            for x0, y0, x1, y1 in strips[c, k]:
                x0, x1 = np.clip([x0, x1], 0, width)
                y0, y1 = np.clip([y0, y1], 0, height)
                out[c, k, y0:y1, x0:x1] = True
    return out


def distance(foreground: np.ndarray, synthetic: np.ndarray, noise: float) -> np.ndarray:
    """The paper's Ψ without its 1/σ: |B ⊗ (1 − A) + (1 − B) ⊗ A| / |A|, with |A| grown by
    ``noise`` times the image's pixels (a share of the view that may stay unexplained, and no
    division by zero for an empty synthetic image). ``synthetic`` (..., H, W); returns (...)."""
    b = foreground
    mismatch = (b * (1.0 - synthetic) + (1.0 - b) * synthetic).sum(axis=(-2, -1))
    return mismatch / (synthetic.sum(axis=(-2, -1)) + noise * b.size)


def leave_one_out_products(factors: np.ndarray) -> np.ndarray:
    """(K, H, W): the product of ``factors`` (K, H, W) over every index but k, from prefix and
    suffix products."""
    ones = np.ones_like(factors[:1])
    before = np.cumprod(np.concatenate([ones, factors[:-1]]), axis=0)
    after = np.cumprod(np.concatenate([ones, factors[:0:-1]]), axis=0)[::-1]
    return before * after


def pom_iteration(q: np.ndarray, foreground: np.ndarray, regions: np.ndarray, prior: float,
                  sigma: float, damping: float, noise: float) -> np.ndarray:
    """One damped mean-field update of the occupancy ``q`` (K,).

    foreground: (M, H, W) float in [0, 1]; regions: (M, K, H, W) bool.
    q_k ← damping q_k + (1 − damping) / (1 + exp(log((1 − ε)/ε) + Σ_c [Ψ(B_c, S_c(k=1)) −
    Ψ(B_c, S_c(k=0))] / σ)), S_c(k=ξ) the synthetic image 1 − Π_j (1 − q_j A_cj) with q_k = ξ.
    """
    q = np.asarray(q, np.float64)
    total = np.zeros(len(q))
    for b, a in zip(foreground.astype(np.float64), regions):
        others = leave_one_out_products(1.0 - q[:, None, None] * a)
        present = 1.0 - others * (1.0 - a)
        absent = 1.0 - others
        total += distance(b, present, noise) - distance(b, absent, noise)
    fresh = 1.0 / (1.0 + np.exp(np.log((1.0 - prior) / prior) + total / sigma))
    return damping * q + (1.0 - damping) * fresh


def pom(foreground: np.ndarray, strips: np.ndarray, iterations: int, prior: float, sigma: float,
        damping: float, noise: float, initial: np.ndarray | None = None,
        views: np.ndarray | None = None, fixed: np.ndarray | None = None) -> np.ndarray:
    """(K,) occupancy after ``iterations`` updates from ``initial`` (default: the prior
    everywhere). ``foreground`` (M, H, W) in [0, 1]; ``strips`` (M, K, S, 4); ``views`` (M,)
    bool, the cameras that count (default all): the others are left out of the sum; ``fixed``
    (K,) bool, cells that keep their initial occupancy."""
    M, H, W = foreground.shape
    if views is not None:
        foreground, strips = foreground[np.asarray(views, bool)], strips[np.asarray(views, bool)]
    regions = cell_regions(strips, H, W)
    q = np.full(strips.shape[1], prior) if initial is None else np.asarray(initial, np.float64)
    q = np.clip(q, 1e-6, 1 - 1e-6)  # as the kernels keep it: log(1 - q) stays finite
    keep = np.zeros(len(q), bool) if fixed is None else np.asarray(fixed, bool)
    for _ in range(iterations):
        q = np.where(keep, q, pom_iteration(q, foreground, regions, prior, sigma, damping, noise))
    return q


def block_foreground(mask: np.ndarray, block: int) -> np.ndarray:
    """(M, ceil(H / block), ceil(W / block)) float: the share of foreground (255) pixels in each
    block × block tile of ``mask`` (M, H, W) uint8; the tiles at the right and bottom edges are
    the pixels they hold."""
    M, H, W = mask.shape
    h, w = -(-H // block), -(-W // block)
    out = np.zeros((M, h, w))
    fg = mask == 255
    for y in range(h):
        for x in range(w):
            tile = fg[:, y * block:(y + 1) * block, x * block:(x + 1) * block]
            out[:, y, x] = tile.mean(axis=(1, 2))
    return out
