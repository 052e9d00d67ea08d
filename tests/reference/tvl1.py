"""A plain numpy TV-L1 optical flow, step for step the scheme of ``kernels/tvl1.cl``.

It follows OpenCV's DualTVL1 (Zach, Pock, Bischof 2007 in the formulation of Sánchez,
Meinhardt-Llopis, Facciolo, IPOL 2013): a bilinear pyramid (no pre-smoothing, levels of at least
16 px), per level ``warps`` warps of I1 and its centred gradient by bicubic interpolation (A = -0.75,
taps outside the image being 0), then up to ``outer`` rounds of [median filter of u, up to ``inner``
primal-dual iterations], stopping a warp once sum |u_new - u|^2 <= epsilon^2 * pixels.
Images are float grey levels (0..255). The tests compare the kernels against this code.
"""

from __future__ import annotations

import numpy as np

from mhtrack.ops.tvl1 import TVL1Params

FLT_EPSILON = np.float32(np.finfo(np.float32).eps)


def level_sizes(height: int, width: int, scales: int, scale_step: float) -> list[tuple[int, int]]:
    """(H, W) of every pyramid level: rounded sizes, stopping before a side drops under 16 px."""
    sizes = [(height, width)]
    for _ in range(1, scales):
        h, w = sizes[-1]
        nh, nw = int(np.rint(h * scale_step)), int(np.rint(w * scale_step))
        if nh < 16 or nw < 16:
            break
        sizes.append((nh, nw))
    return sizes


def resize_bilinear(img: np.ndarray, out_h: int, out_w: int, scale_y: float, scale_x: float) -> np.ndarray:
    """OpenCV's INTER_LINEAR mapping: source = (dst + 0.5) * scale - 0.5, clamped to the image."""
    h, w = img.shape
    sy = np.clip((np.arange(out_h, dtype=np.float32) + 0.5) * np.float32(scale_y) - 0.5, 0, h - 1)
    sx = np.clip((np.arange(out_w, dtype=np.float32) + 0.5) * np.float32(scale_x) - 0.5, 0, w - 1)
    y0, x0 = np.floor(sy).astype(int), np.floor(sx).astype(int)
    fy, fx = (sy - y0)[:, None], (sx - x0)[None, :]
    y1, x1 = np.minimum(y0 + 1, h - 1), np.minimum(x0 + 1, w - 1)
    top = img[y0][:, x0] * (1 - fx) + img[y0][:, x1] * fx
    bottom = img[y1][:, x0] * (1 - fx) + img[y1][:, x1] * fx
    return (top * (1 - fy) + bottom * fy).astype(np.float32)


def centred_gradient(img: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    p = np.pad(img, 1, mode="edge")
    return (0.5 * (p[1:-1, 2:] - p[1:-1, :-2])).astype(np.float32), \
           (0.5 * (p[2:, 1:-1] - p[:-2, 1:-1])).astype(np.float32)


def _cubic_weights(f: np.ndarray) -> list[np.ndarray]:
    a = np.float32(-0.75)

    def near(t):
        return ((a + 2) * t - (a + 3)) * t * t + 1

    def far(t):
        return ((a * t - 5 * a) * t + 8 * a) * t - 4 * a
    return [far(1 + f), near(f), near(1 - f), far(2 - f)]


def warp_bicubic(images: list[np.ndarray], u1: np.ndarray, u2: np.ndarray) -> list[np.ndarray]:
    """Each image sampled at (x + u1, y + u2), bicubic, taps outside the image being 0 (OpenCV's
    remap with BORDER_CONSTANT)."""
    h, w = u1.shape
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
    px = np.clip(xs + u1, -2.0, w + 1.0)
    py = np.clip(ys + u2, -2.0, h + 1.0)
    x0, y0 = np.floor(px), np.floor(py)
    wx, wy = _cubic_weights(px - x0), _cubic_weights(py - y0)
    x0, y0 = x0.astype(int), y0.astype(int)
    out = [np.zeros((h, w), np.float32) for _ in images]
    for j in range(4):
        yy = y0 + j - 1
        for i in range(4):
            xx = x0 + i - 1
            inside = (yy >= 0) & (yy < h) & (xx >= 0) & (xx < w)
            weight = np.where(inside, wy[j] * wx[i], 0)
            for o, img in zip(out, images):
                o += weight * img[np.clip(yy, 0, h - 1), np.clip(xx, 0, w - 1)]
    return out


def median(img: np.ndarray, size: int) -> np.ndarray:
    r = size // 2
    p = np.pad(img, r, mode="edge")
    h, w = img.shape
    stack = np.stack([p[j:j + h, i:i + w] for j in range(size) for i in range(size)])
    return np.median(stack, axis=0).astype(np.float32)


def threshold_step(u1, u2, ix, iy, rho_c, lt):
    """v = TH(u): the pointwise minimiser of the linearised data term plus the coupling."""
    rho = rho_c + ix * u1 + iy * u2
    g = ix * ix + iy * iy
    thr = lt * g
    k = np.where(g > FLT_EPSILON, np.clip(-rho / np.maximum(g, FLT_EPSILON), -lt, lt),
                 np.where(rho < -thr, lt, np.where(rho > thr, -lt, 0.0)))
    return u1 + k * ix, u2 + k * iy


def divergence(px: np.ndarray, py: np.ndarray) -> np.ndarray:
    """Backward differences, zero outside the image (the adjoint of the forward gradient)."""
    d = px.copy()
    d[:, 1:] -= px[:, :-1]
    d += py
    d[1:, :] -= py[:-1, :]
    return d


def forward_gradient(u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    gx = np.zeros_like(u)
    gy = np.zeros_like(u)
    gx[:, :-1] = u[:, 1:] - u[:, :-1]
    gy[:-1, :] = u[1:, :] - u[:-1, :]
    return gx, gy


def iterate(u1, u2, p, ix, iy, rho_c, lt, theta, taut):
    """One primal-dual iteration; returns (u1, u2, p, sum of squared updates)."""
    v1, v2 = threshold_step(u1, u2, ix, iy, rho_c, lt)
    n1 = v1 + theta * divergence(p[0], p[1])
    n2 = v2 + theta * divergence(p[2], p[3])
    error = float(np.sum((n1 - u1) ** 2 + (n2 - u2) ** 2, dtype=np.float64))
    g1x, g1y = forward_gradient(n1)
    g2x, g2y = forward_gradient(n2)
    ng1 = 1 + taut * np.sqrt(g1x * g1x + g1y * g1y)
    ng2 = 1 + taut * np.sqrt(g2x * g2x + g2y * g2y)
    p = np.stack([(p[0] + taut * g1x) / ng1, (p[1] + taut * g1y) / ng1,
                  (p[2] + taut * g2x) / ng2, (p[3] + taut * g2y) / ng2]).astype(np.float32)
    return n1.astype(np.float32), n2.astype(np.float32), p, error


def one_level(i0, i1, u1, u2, prm: TVL1Params, stats: dict | None = None):
    """All warps of one pyramid level, from the initial flow (u1, u2)."""
    h, w = i0.shape
    lt = np.float32(prm.lambda_ * prm.theta)
    taut = np.float32(prm.tau / prm.theta)
    theta = np.float32(prm.theta)
    stop = prm.epsilon * prm.epsilon * h * w
    i1x, i1y = centred_gradient(i1)
    p = np.zeros((4, h, w), np.float32)
    for _ in range(prm.warps):
        i1w, ix, iy = warp_bicubic([i1, i1x, i1y], u1, u2)
        rho_c = i1w - ix * u1 - iy * u2 - i0
        error = np.inf
        for _ in range(prm.outer_iterations):
            if error <= stop:
                break
            if prm.median_filter > 1:
                u1, u2 = median(u1, prm.median_filter), median(u2, prm.median_filter)
            for _ in range(prm.inner_iterations):
                if error <= stop:
                    break
                u1, u2, p, error = iterate(u1, u2, p, ix, iy, rho_c, lt, theta, taut)
                if stats is not None:
                    stats["iterations"] = stats.get("iterations", 0) + 1
    return u1, u2


def tvl1(frame0: np.ndarray, frame1: np.ndarray, prm: TVL1Params = TVL1Params(),
         stats: dict | None = None) -> np.ndarray:
    """Flow (H, W, 2) float32 in pixels from ``frame0`` to ``frame1`` (grey, float 0..255 or uint8)."""
    i0 = [np.asarray(frame0, np.float32)]
    i1 = [np.asarray(frame1, np.float32)]
    sizes = level_sizes(*i0[0].shape, prm.scales, prm.scale_step)
    inv = 1.0 / prm.scale_step
    for h, w in sizes[1:]:
        i0.append(resize_bilinear(i0[-1], h, w, inv, inv))
        i1.append(resize_bilinear(i1[-1], h, w, inv, inv))
    u1 = np.zeros(sizes[-1], np.float32)
    u2 = np.zeros(sizes[-1], np.float32)
    for s in range(len(sizes) - 1, -1, -1):
        u1, u2 = one_level(i0[s], i1[s], u1, u2, prm, stats)
        if s == 0:
            break
        (h, w), (ch, cw) = sizes[s - 1], sizes[s]
        u1 = resize_bilinear(u1, h, w, ch / h, cw / w) * np.float32(inv)
        u2 = resize_bilinear(u2, h, w, ch / h, cw / w) * np.float32(inv)
    return np.stack([u1, u2], axis=-1)
