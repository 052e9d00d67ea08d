"""Numpy references of the pre-processing: the MOG2 update (written from OpenCV's CPU path, one
mode at a time over all pixels, in float32 like the kernel), the H-S bins of cv2's 8-bit HSV and
the V histogram. Independent of the kernel's code: this is a sequential per-mode formulation with
explicit swaps, the kernel a select-based one."""

from __future__ import annotations

import numpy as np

from mhtrack.ops.bgsub import BgsubParams

f32 = np.float32


class Mog2Reference:
    """MOG2 on N pixels of 3 channels: ``weight`` and ``variance`` (N, K), ``mean`` (N, K, 3),
    ``modes_used`` (N,). ``storage='float16'`` rounds the stored model to float16 after each frame,
    as the kernel's half storage does."""

    def __init__(self, pixels: int, modes: int, detect_shadows: bool, storage: str = "float32"):
        self.K = modes
        self.detect_shadows = detect_shadows
        self.storage = storage
        self.weight = np.zeros((pixels, modes), f32)
        self.mean = np.zeros((pixels, modes, 3), f32)
        self.variance = np.zeros((pixels, modes), f32)
        self.modes_used = np.zeros(pixels, np.int32)

    def _swap_down(self, where, i):
        """Swap mode i and i-1 of the pixels ``where``."""
        for arr in (self.weight, self.variance, self.mean):
            a, b = arr[where, i].copy(), arr[where, i - 1].copy()
            arr[where, i], arr[where, i - 1] = b, a

    def apply(self, data_u8: np.ndarray, prm: BgsubParams, frozen: np.ndarray | None = None) -> np.ndarray:
        """Update with ``data_u8`` (N, 3) BGR uint8; returns the mask (N,) uint8 (0/127/255).
        ``frozen`` (N,) bool: these pixels are not learned; they keep their model and get
        :meth:`classify`'s mask."""
        if frozen is None or not frozen.any():
            return self._update(data_u8, prm)
        kept = [arr[frozen].copy() for arr in (self.weight, self.mean, self.variance, self.modes_used)]
        still = self.classify(data_u8, prm)[frozen]
        mask = self._update(data_u8, prm)
        for arr, old in zip((self.weight, self.mean, self.variance, self.modes_used), kept):
            arr[frozen] = old
        mask[frozen] = still
        return mask

    def classify(self, data_u8: np.ndarray, prm: BgsubParams) -> np.ndarray:
        """MOG2's mask of ``data_u8`` (N, 3) against the model as it is, nothing learned: modes in
        order, the first within Tg variances ends the search; background when a mode within Tb
        variances is found while the weights before it sum to less than TB; else the shadow test
        over the modes until their weights pass TB."""
        x = data_u8.astype(f32)
        n, w, mu, var = self.modes_used, self.weight, self.mean, self.variance
        N = len(x)
        background, found = np.zeros(N, bool), np.zeros(N, bool)
        before = np.zeros(N, f32)
        for k in range(self.K):
            look = (k < n) & ~found
            d = mu[:, k] - x
            dist2 = (d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1]) + d[:, 2] * d[:, 2]
            background |= look & (before < prm.background_ratio) & (dist2 < prm.var_threshold * var[:, k])
            found |= look & (dist2 < prm.var_threshold_gen * var[:, k])
            before = np.where(k < n, before + w[:, k], before).astype(f32)
        shadow = np.zeros(N, bool)
        if self.detect_shadows:
            shadow = self._shadow(x, background, prm)
        return np.where(background, 0, np.where(shadow, 127, 255)).astype(np.uint8)

    def _shadow(self, x: np.ndarray, background: np.ndarray, prm: BgsubParams) -> np.ndarray:
        """The shadow test (Prati et al.) of the pixels that are not background, on the model."""
        mu, var, w, n, N = self.mean, self.variance, self.weight, self.modes_used, len(x)
        shadow = np.zeros(N, bool)
        done = background.copy()
        tw = np.zeros(N, f32)
        for k in range(self.K):
            active = ~done & (k < n)
            m = mu[:, k]
            num = (x[:, 0] * m[:, 0] + x[:, 1] * m[:, 1]) + x[:, 2] * m[:, 2]
            den = (m[:, 0] * m[:, 0] + m[:, 1] * m[:, 1]) + m[:, 2] * m[:, 2]
            zero = den == 0
            a = num / np.where(zero, f32(1), den)
            e = a[:, None] * m - x
            dist2a = (e[:, 0] * e[:, 0] + e[:, 1] * e[:, 1]) + e[:, 2] * e[:, 2]
            hit = (active & ~zero & (num <= den) & (num >= prm.shadow_tau * den)
                   & (dist2a < prm.var_threshold * var[:, k] * a * a))
            shadow |= hit
            tw = np.where(active, tw + w[:, k], tw).astype(f32)
            done |= active & (zero | hit | (tw > prm.background_ratio))
        return shadow

    def _update(self, data_u8: np.ndarray, prm: BgsubParams) -> np.ndarray:
        N, K = len(data_u8), self.K
        x = data_u8.astype(f32)
        alpha, alpha1, prune = prm.alpha, f32(1) - prm.alpha, prm.prune
        n = self.modes_used.copy()
        background = np.zeros(N, bool)
        fits = np.zeros(N, bool)
        total = np.zeros(N, f32)
        w, mu, var = self.weight, self.mean, self.variance
        for k in range(K):
            visit = k < n
            test = visit & ~fits
            weight = alpha1 * w[:, k] + prune
            d = mu[:, k] - x
            dist2 = (d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1]) + d[:, 2] * d[:, 2]
            background |= test & (total < prm.background_ratio) & (dist2 < prm.var_threshold * var[:, k])
            match = test & (dist2 < prm.var_threshold_gen * var[:, k])
            weight = np.where(match, weight + alpha, weight)
            with np.errstate(divide="ignore", invalid="ignore"):
                gain = alpha / weight
            mu[match, k] = mu[match, k] - gain[match, None] * d[match]
            vnew = var[:, k] + gain * (dist2 - var[:, k])
            vnew = np.where(vnew > prm.var_min, vnew, prm.var_min)
            vnew = np.where(vnew < prm.var_max, vnew, prm.var_max)
            var[match, k] = vnew[match]
            fits |= match
            # bubble the matched mode up at once (OpenCV), comparing with this frame's weights
            pos = np.full(N, k)
            moving = match.copy()
            for i in range(k, 0, -1):
                sw = moving & ~(weight < w[:, i - 1])
                self._swap_down(sw, i)
                pos = np.where(sw, i - 1, pos)
                moving = sw
            pruned = visit & (weight < -prune)
            weight = np.where(pruned, f32(0), weight).astype(f32)
            n = n - pruned
            rows = np.nonzero(visit)[0]
            w[rows, pos[rows]] = weight[rows]
            total = np.where(visit, total + weight, total).astype(f32)
        with np.errstate(divide="ignore"):
            inv = np.where(np.abs(total) > np.finfo(f32).eps, f32(1) / total, f32(0)).astype(f32)
        for k in range(K):
            w[:, k] = np.where(k < n, w[:, k] * inv, w[:, k])
        add = ~fits & (alpha > 0)
        slot = np.where(n == K, K - 1, n)
        n_new = np.where(n == K, K, n + 1)
        for k in range(K):
            at = add & (slot == k)
            scale = add & (k < n_new - 1)
            w[scale, k] = w[scale, k] * alpha1
            w[at, k] = np.where(n_new[at] == 1, f32(1), alpha)
            mu[at, k] = x[at]
            var[at, k] = prm.var_init
        moving = add.copy()
        for i in range(K - 1, 0, -1):
            here = moving & (i <= slot)
            sw = here & ~(alpha < w[:, i - 1])
            self._swap_down(sw, i)
            moving = np.where(here, sw, moving)
        n = np.where(add, n_new, n)
        self.modes_used = n

        shadow = self._shadow(x, background, prm) if self.detect_shadows else np.zeros(N, bool)
        if self.storage == "float16":
            for arr in (self.weight, self.mean, self.variance):
                arr[...] = arr.astype(np.float16).astype(f32)
        return np.where(background, 0, np.where(shadow, 127, 255)).astype(np.uint8)


def hs_bin_of(hsv: np.ndarray, h_bins: int, s_bins: int) -> np.ndarray:
    """Bin index ``h_bin * s_bins + s_bin`` of 8-bit HSV (..., 3) (H in [0, 180), S in [0, 255])."""
    h = hsv[..., 0].astype(np.int64)
    s = hsv[..., 1].astype(np.int64)
    return (h * h_bins // 180) * s_bins + s * s_bins // 256


def v_histogram(bgr: np.ndarray, bins: int) -> np.ndarray:
    """Counts of ``V * bins // 256`` over all pixels of (H, W, 3) BGR."""
    v = bgr.max(axis=-1).astype(np.int64)
    return np.bincount((v * bins // 256).ravel(), minlength=bins)
