"""Hypothesis kernels on the thesis's set-up: 4 ceiling cameras at 752 x 480, 2000 hypotheses.

Cases (each against the best CPU way to get the same numbers, in the same run):
* projection of 2000 boxes (16,000 corners) into 4 cameras with distortion vs a vectorised numpy
  projection of the same model;
* colour distances with every pixel of each region, and with the default subsampling (stride 2), vs
  the OpenCV loop ``cv2.calcHist`` + ``cv2.compareHist(HISTCMP_BHATTACHARYYA)`` over all 8000
  regions with every pixel; the error that subsampling adds is recorded;
* colour + flow distances (the tracker's call) at the default stride;
* the occlusion raster of 10 targets in 4 cameras vs a numpy painter's algorithm.
"""

from __future__ import annotations

import cv2
import numpy as np

from bench.harness import Case
from mhtrack.camera import Camera

WIDTH, HEIGHT, M = 752, 480, 4
BOX = (0.2, 0.3, 1.8)


def ceiling_cameras(rng) -> list[Camera]:
    """Four cameras in the corners of a 6 x 6 m room, 3 m up, looking at its centre, mild distortion."""
    cams = []
    for i, (x, y) in enumerate([(0.0, 0.0), (6.0, 0.0), (0.0, 6.0), (6.0, 6.0)]):
        c = Camera.look_at(f"cam{i}", (x, y, 3.0), (3.0, 3.0, 0.6), (WIDTH, HEIGHT), 85.0)
        dist = np.array([-0.25, 0.08, 0.001, -0.001, -0.01]) * rng.uniform(0.8, 1.2, 5)
        cams.append(Camera(c.name, c.K, dist, c.R, c.t, WIDTH, HEIGHT))
    return cams


def hypotheses(rng, n_targets: int, n_particles: int, spread: float = 0.1):
    """Targets in the middle of the room and their particles (P, 3), grouped by target."""
    targets = np.column_stack([rng.uniform(1.5, 4.5, n_targets), rng.uniform(1.5, 4.5, n_targets),
                               np.zeros(n_targets)])
    counts = np.full(n_targets, n_particles // n_targets)
    counts[: n_particles - counts.sum()] += 1
    particles = np.repeat(targets, counts, axis=0)
    particles[:, :2] += rng.normal(0, spread, (n_particles, 2))
    return targets, counts, particles


def frames(rng, cameras, targets, hs_bins=(10, 10)):
    """HSV images, foreground masks and bin images: noise foreground plus each target's box filled with
    a few colours, as the pre-processing would produce; and a flow field at half scale."""
    from mhtrack.ops.project import box_corners
    # a background of 40 x 40 px patches in 10 colours with some noise (floors, walls, furniture)
    palette = np.column_stack([rng.uniform(0, 180, 10), rng.uniform(0, 255, 10)])
    patch = rng.integers(0, 10, (M, -(-HEIGHT // 40), -(-WIDTH // 40)))
    colour = palette[np.repeat(np.repeat(patch, 40, axis=1), 40, axis=2)[:, :HEIGHT, :WIDTH]]
    hsv = rng.integers(0, 256, (M, HEIGHT, WIDTH, 3), dtype=np.uint8)
    hsv[..., 0] = np.clip(colour[..., 0] + rng.normal(0, 4, (M, HEIGHT, WIDTH)), 0, 179)
    hsv[..., 1] = np.clip(colour[..., 1] + rng.normal(0, 10, (M, HEIGHT, WIDTH)), 0, 255)
    mask = ((rng.random((M, HEIGHT, WIDTH)) < 0.03) * 255).astype(np.uint8)
    corners = box_corners(targets, BOX)
    for m, cam in enumerate(cameras):
        uv, _ = cam.project(corners)
        for t in range(len(targets)):
            x0, y0 = np.clip(np.floor(uv[t].min(axis=0)).astype(int), 0, [WIDTH, HEIGHT])
            x1, y1 = np.clip(np.ceil(uv[t].max(axis=0)).astype(int), 0, [WIDTH, HEIGHT])
            mask[m, y0:y1, x0:x1] = np.where(rng.random((y1 - y0, x1 - x0)) < 0.85, 255, 0)
            # clothing: three bands of spread colours; 15 % clutter keeps random colours, so that the
            # appearance models use ~40 of the 100 bins, as real person boxes do (TUD-Campus: 36-46)
            for band in np.array_split(np.arange(y0, y1), 3):
                if band.size:
                    shape = (band.size, x1 - x0)
                    keep = rng.random(shape) < 0.15
                    h = np.clip(rng.normal(rng.uniform(0, 180), 10, shape), 0, 179)
                    sat = np.clip(rng.normal(rng.uniform(60, 230), 35, shape), 0, 255)
                    rows = hsv[m, band[0]:band[-1] + 1, x0:x1]
                    rows[..., 0] = np.where(keep, rows[..., 0], h)
                    rows[..., 1] = np.where(keep, rows[..., 1], sat)
    hb, sb = hs_bins
    h_bin = np.minimum(hsv[..., 0].astype(np.int32) * hb // 180, hb - 1)
    s_bin = np.minimum(hsv[..., 1].astype(np.int32) * sb // 256, sb - 1)
    bins = np.where(mask > 0, h_bin * sb + s_bin, 255).astype(np.uint8)
    flow = rng.normal(0, 1.5, (M, HEIGHT // 2, WIDTH // 2, 2)).astype(np.float32)
    return hsv, mask, bins, flow


def opencv_colour_distances(hsv, mask, regions, references, target_of, hs_bins=(10, 10)):
    """The OpenCV loop: calcHist + compareHist(BHATTACHARYYA) for every region of every camera."""
    P, Mc = regions.shape[:2]
    out = np.ones((P, Mc), np.float32)
    ranges = [0, 180, 0, 256]
    for m in range(Mc):
        img, msk = hsv[m], mask[m]
        for p in range(P):
            x0, y0, x1, y1 = regions[p, m]
            if x0 >= x1 or y0 >= y1:
                continue
            hist = cv2.calcHist([img[y0:y1, x0:x1]], [0, 1], msk[y0:y1, x0:x1], list(hs_bins), ranges)
            out[p, m] = cv2.compareHist(hist, references[target_of[p], m], cv2.HISTCMP_BHATTACHARYYA)
    return out


def estimate_shift_mm(particles, counts, colour_a, colour_b, lam=0.08):
    """Largest distance (mm) between the targets' weighted-mean positions (Eq. 3.16) under the
    likelihood exp(-sum_m B_m^2 / lambda) (Eq. 3.13, colour only) from two sets of distances."""
    shift, start = 0.0, 0
    for n in counts:
        sl = slice(start, start + n)
        means = []
        for colour in (colour_a, colour_b):
            e = (colour[sl].astype(np.float64) ** 2).sum(axis=1) / lam
            w = np.exp(-(e - e.min()))
            means.append((w[:, None] * particles[sl]).sum(axis=0) / w.sum())
        shift = max(shift, float(np.linalg.norm(means[0] - means[1])) * 1e3)
        start += n
    return shift


def numpy_flow_distances(flow, regions, motion, scale=0.5, n_dir=8, min_mag=0.3):
    """Flow distances by numpy: direction bins and magnitudes of the whole field once, then a weighted
    bincount per region against the soft-assigned reference direction."""
    P, Mc = regions.shape[:2]
    fh, fw = flow.shape[1:3]
    mag = np.hypot(flow[..., 0], flow[..., 1])
    width = 2 * np.pi / n_dir
    k = np.round(np.arctan2(flow[..., 1], flow[..., 0]) / width).astype(np.int64) % n_dir
    weight = np.where(mag >= min_mag * scale, mag, 0.0)
    a = np.arctan2(motion[..., 1], motion[..., 0]) / width
    k0 = np.floor(a).astype(np.int64) % n_dir
    frac = a - np.floor(a)
    out = np.ones((P, Mc), np.float32)
    fx0 = np.clip(np.floor(regions[..., 0] * scale), 0, fw).astype(int)
    fy0 = np.clip(np.floor(regions[..., 1] * scale), 0, fh).astype(int)
    fx1 = np.clip(np.ceil(regions[..., 2] * scale), 0, fw).astype(int)
    fy1 = np.clip(np.ceil(regions[..., 3] * scale), 0, fh).astype(int)
    for m in range(Mc):
        for p in range(P):
            if fx0[p, m] >= fx1[p, m] or fy0[p, m] >= fy1[p, m] or not (motion[p, m] != 0).any():
                continue
            w = weight[m, fy0[p, m]:fy1[p, m], fx0[p, m]:fx1[p, m]].ravel()
            hist = np.bincount(k[m, fy0[p, m]:fy1[p, m], fx0[p, m]:fx1[p, m]].ravel(), w, n_dir)
            total = hist.sum()
            if total > 0:
                bc = np.sqrt(hist[k0[p, m]] / total * (1 - frac[p, m])) \
                    + np.sqrt(hist[(k0[p, m] + 1) % n_dir] / total * frac[p, m])
                out[p, m] = np.sqrt(max(0.0, 1 - bc))
    return out


def numpy_projection(cameras, positions):
    """Vectorised float32 numpy projection of the 8 corners of every box into every camera (the same
    model, full distortion), reduced to the bounding rectangles and an all-corners-in-front flag."""
    from mhtrack.ops.project import box_corners
    corners = box_corners(positions, BOX).reshape(-1, 3).astype(np.float32)
    out = []
    for cam in cameras:
        pc = corners @ cam.R.T.astype(np.float32) + cam.t.astype(np.float32)
        z = pc[:, 2]
        inv_z = 1.0 / np.maximum(z, np.float32(0.01))
        x, y = pc[:, 0] * inv_z, pc[:, 1] * inv_z
        k1, k2, p1, p2, k3, k4, k5, k6, s1, s2, s3, s4 = cam.dist.astype(np.float32)
        r2 = x * x + y * y
        r4 = r2 * r2
        radial = (1 + k1 * r2 + k2 * r4 + k3 * r4 * r2) / (1 + k4 * r2 + k5 * r4 + k6 * r4 * r2)
        xy2 = 2 * x * y
        fx, fy, cx, cy = cam.K[[0, 1, 0, 1], [0, 1, 2, 2]].astype(np.float32)
        u = fx * (x * radial + p1 * xy2 + p2 * (r2 + 2 * x * x) + s1 * r2 + s2 * r4) + cx
        v = fy * (y * radial + p1 * (r2 + 2 * y * y) + p2 * xy2 + s3 * r2 + s4 * r4) + cy
        u, v = u.reshape(-1, 8), v.reshape(-1, 8)
        out.append((u.min(axis=1), v.min(axis=1), u.max(axis=1), v.max(axis=1),
                    (z.reshape(-1, 8) >= 0.01).all(axis=1)))
    return out


def _likelihood_state(device, rng, n_targets, stride):
    from mhtrack.ops.likelihood import HypothesisLikelihood
    from mhtrack.ops.project import BoxProjector
    cameras = ceiling_cameras(rng)
    targets, counts, particles = hypotheses(rng, n_targets, 2000)
    hsv, mask, bins, flow = frames(rng, cameras, targets)
    projector = BoxProjector(device, cameras, BOX)
    boxes = projector.project(particles, rng.normal(0, 1, particles.shape), 0.04)
    host = boxes.read(device.queue)
    regions = host["regions"]
    target_of = np.repeat(np.arange(n_targets), counts)
    # references: each target's histogram at its own position in every view
    ref_boxes = projector.project(targets, prefix="ref").read(device.queue)["regions"]
    refs = np.zeros((n_targets, M, 10, 10), np.float32)
    for t in range(n_targets):
        for m in range(M):
            x0, y0, x1, y1 = ref_boxes[t, m]
            if x0 < x1 and y0 < y1:
                refs[t, m] = cv2.calcHist([hsv[m, y0:y1, x0:x1]], [0, 1], mask[m, y0:y1, x0:x1], [10, 10],
                                          [0, 180, 0, 256])
    lik = {s: HypothesisLikelihood(device, M, WIDTH, HEIGHT, pixel_stride=s, flow_scale=0.5,
                                   flow_size=(WIDTH // 2, HEIGHT // 2)) for s in (1, stride)}
    area = (regions[..., 2] - regions[..., 0]) * (regions[..., 3] - regions[..., 1])
    return {"hsv": hsv, "mask": mask, "regions": regions, "refs": refs, "target_of": target_of,
            "flow_host": flow, "motion": host["motion_px"], "counts": counts, "boxes": boxes,
            "bins": device.to_device(bins), "flow": device.to_device(flow), "particles": particles,
            "lik": lik, "stride": stride, "area": float(area.mean())}


def register(suite) -> None:
    device = suite.device

    def proj_setup(rng):
        from mhtrack.ops.project import BoxProjector
        cameras = ceiling_cameras(rng)
        _, _, particles = hypotheses(rng, 4, 2000)
        return {"cameras": cameras, "particles": particles, "projector": BoxProjector(device, cameras, BOX),
                "velocities": rng.normal(0, 1, particles.shape)}

    def proj_ours(s):
        s["projector"].project(s["particles"], s["velocities"], 0.04)
        device.queue.finish()

    suite.add(Case("project_boxes", "2000 boxes x 4 cams", proj_setup, proj_ours,
                   lambda s: numpy_projection(s["cameras"], s["particles"]), "numpy vectorised projection",
                   bytes_moved=2000 * 24 + 8000 * 36, repeats=30))

    from mhtrack.config import from_dict
    tracker_defaults = from_dict({}).tracker
    head_box, head_bottom = tracker_defaults.head_box, tracker_defaults.head_bottom

    def bounds_setup(rng):
        from mhtrack.ops.project import BoxProjector
        state = proj_setup(rng)
        state["heads"] = BoxProjector(device, state["cameras"], head_box)
        return state

    def bounds_ours(s):
        s["heads"].bounds(s["particles"], head_bottom)
        device.queue.finish()

    def bounds_reference(s):
        from mhtrack.tracking.detection import box_rectangles
        raised = s["particles"] + [0.0, 0.0, head_bottom]
        return [box_rectangles(cam, raised, head_box) for cam in s["cameras"]]

    def bounds_extra(s):
        got = s["heads"].bounds(s["particles"], head_bottom).read(device.queue)
        want = bounds_reference(s)
        same = np.mean([np.all(got["rects"][m] == w[0], axis=1).mean() for m, w in enumerate(want)])
        return {"rectangles equal": float(same),
                "in view equal": float(np.mean([(got["in_view"][m] == w[1]).mean() for m, w in enumerate(want)]))}

    suite.add(Case("project_box_bounds (head boxes)", "2000 boxes x 4 cams", bounds_setup, bounds_ours,
                   bounds_reference, "numpy float64 (box_rectangles)",
                   bytes_moved=2000 * 12 + 8000 * 17, repeats=30, extra=bounds_extra))

    for n_targets in (1, 4):
        for stride in (1, 2):
            def setup(rng, n_targets=n_targets, stride=stride):
                return _likelihood_state(device, rng, n_targets, stride)

            def ours(s):
                s["result"] = s["lik"][s["stride"]].compute(s["boxes"], s["counts"], s["bins"],
                                                            s["refs"].reshape(len(s["counts"]), M, -1))

            def reference(s):
                s["reference"] = opencv_colour_distances(s["hsv"], s["mask"], s["regions"], s["refs"],
                                                         s["target_of"])

            def extra(s):
                full = s["lik"][1].compute(s["boxes"], s["counts"], s["bins"],
                                           s["refs"].reshape(len(s["counts"]), M, -1)).colour
                ref = opencv_colour_distances(s["hsv"], s["mask"], s["regions"], s["refs"], s["target_of"])
                got = s["result"].colour
                return {"mean region px": s["area"], "max err vs OpenCV": float(np.abs(got - ref).max()),
                        "mean err vs OpenCV": float(np.abs(got - ref).mean()),
                        "max err stride 1": float(np.abs(full - ref).max()),
                        "estimate shift mm": estimate_shift_mm(s["particles"], s["counts"], got, ref)}

            size = f"{n_targets} target{'s' if n_targets > 1 else ''}, 2000 hyp x 4 cams"
            suite.add(Case(f"colour_distance stride {stride}", size,
                           setup, ours, reference, "cv2.calcHist+compareHist loop, every pixel",
                           bytes_moved=M * WIDTH * HEIGHT, repeats=10, warmup=2, extra=extra))

    def both_setup(rng):
        return _likelihood_state(device, rng, 4, 2)

    def both_ours(s):
        s["result"] = s["lik"][2].compute(s["boxes"], s["counts"], s["bins"], s["refs"].reshape(4, M, -1),
                                          s["flow"])

    def both_reference(s):
        opencv_colour_distances(s["hsv"], s["mask"], s["regions"], s["refs"], s["target_of"])
        numpy_flow_distances(s["flow_host"], s["regions"], s["motion"])

    def both_extra(s):
        ref = numpy_flow_distances(s["flow_host"], s["regions"], s["motion"])
        return {"flow max err vs numpy": float(np.abs(s["result"].flow - ref).max())}

    suite.add(Case("colour+flow distance stride 2", "4 targets, 2000 hyp x 4 cams", both_setup, both_ours,
                   both_reference, "cv2 colour loop + numpy flow loop", bytes_moved=M * WIDTH * HEIGHT * 3,
                   repeats=10, warmup=2, extra=both_extra))
