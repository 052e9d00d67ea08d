"""The simulator: frame sets of the thesis's 4-camera lab (752x480) per second.

No CPU library renders this scene, so the full render has no reference ('-'); its figure is the
frame-set rate (the issue asks for >= 10 per second on the 2-core CI machine). The camera stage has
one: our in-shader Poisson noise, gain, clipping and 8-bit quantisation of four float radiance
images with the read-back, against numpy's Poisson sampler doing the same on the same images.
The last case adds PNG writing, overlapped with the next render as ``mhtrack simulate`` does it
(its time per frame set is the steady-state throughput).
"""

from __future__ import annotations

import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import cv2
import numpy as np

from bench.harness import Case
from mhtrack.simulator.render import NOISE_DN_PER_ELECTRON, Renderer
from mhtrack.simulator.scenario import load_scenario
from mhtrack.simulator.writer import PNG_PARAMS

SCENARIO = Path(__file__).resolve().parents[1] / "configs" / "scenarios" / "s5_2_1_four_targets.toml"
_state = {}


def _renderer() -> Renderer:
    if "renderer" not in _state:
        _state["renderer"] = Renderer(load_scenario(SCENARIO))
    return _state["renderer"]


def _frames(rng) -> dict:
    r = _renderer()
    frame = int(rng.integers(380, 560))  # all four targets in view
    return {"frame": frame, "t_cpu": 0.0, "n": 0, "r": r}


def _render(st):
    c0 = time.process_time()
    st["r"].render(st["frame"])
    st["t_cpu"] += time.process_time() - c0
    st["n"] += 1


def _cpu_note(st) -> dict:
    return {"CPU ms per set": 1e3 * st["t_cpu"] / max(st["n"], 1)}


def _noise_setup(rng) -> dict:
    r = _renderer()
    frame = int(rng.integers(380, 560))
    # pass 1 of the two-pass path leaves each camera's float radiance on the GPU; numpy gets a copy
    r._draw(frame, True, 1.0, None, r.gains, 0.0, None)
    radiance = [np.frombuffer(v.radiance.read(), dtype=np.float32).reshape(v.camera.height, v.camera.width, 4)
                [..., :3].astype(np.float32) for v in r._views]
    return {"r": r, "frame": frame, "radiance": radiance, "rng": np.random.default_rng(int(rng.integers(1 << 31)))}


def _noise_ours(st):
    r = st["r"]
    r._camera_pass(st["frame"], r.gains, 1.0, 0)
    for v in r._views:
        v.post_fbo.read_into(v.bgr, components=3, alignment=1)


def _noise_numpy(st):
    k = NOISE_DN_PER_ELECTRON
    for e in st["radiance"]:
        dn = st["rng"].poisson(e[..., ::-1] * (255.0 / k)) * k
        np.clip(np.floor(dn + 0.5), 0, 255).astype(np.uint8)


def _png_setup(rng) -> dict:
    st = _frames(rng)
    st["dir"] = tempfile.TemporaryDirectory()
    st["pool"] = ThreadPoolExecutor(max_workers=2)
    return st


def _png_ours(st):
    # as mhtrack simulate does it: this frame set renders while the previous one is encoded
    fs = st["r"].render(st["frame"])
    for f in st.get("pending", []):
        f.result()
    st["pending"] = [st["pool"].submit(cv2.imwrite, f"{st['dir'].name}/{m}.png", img, PNG_PARAMS)
                     for m, img in enumerate(fs.images)]


def register(suite) -> None:
    size = "4 x 752x480"
    readback = 4 * 752 * 480 * (3 + 4)  # BGR images and the float V image
    suite.add(Case("simulator: render + noise + read-back (frame set)", size, _frames, _render, None,
                   "- (no CPU library renders the scene)", readback, repeats=20, warmup=3,
                   extra=_cpu_note))
    suite.add(Case("simulator: camera noise + 8-bit + read-back", size, _noise_setup, _noise_ours, _noise_numpy,
                   "numpy Generator.poisson", 4 * 752 * 480 * (8 + 3), repeats=20, warmup=3))
    suite.add(Case("simulator: frame set to PNG (render + cv2.imwrite)", size, _png_setup, _png_ours, None,
                   "-", readback, repeats=10, warmup=2))
