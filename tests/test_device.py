import subprocess
import sys

import numpy as np
import pyopencl as cl
import pytest

from camera_helpers import random_camera, random_points
from conftest import FIXTURES
from mhtrack.device import (Device, DeviceError, KernelBuildError, choose_device, describe, list_devices,
                            typed_kernel)


def test_info_lists_pocl_and_the_choice():
    out = subprocess.run([sys.executable, "-m", "mhtrack", "info"], capture_output=True, text=True,
                         check=True).stdout
    assert "Portable Computing Language" in out
    assert "mhtrack would use:" in out


def test_auto_prefers_gpu_then_pocl():
    chosen = choose_device("auto")
    kinds = [d.type for d in list_devices()]
    if any(k & cl.device_type.GPU for k in kinds):
        assert chosen.type & cl.device_type.GPU
    else:
        assert "portable" in chosen.platform.name.lower() or not any(
            "portable" in d.platform.name.lower() for d in list_devices())


def test_choose_by_substring_and_unknown_name(monkeypatch):
    first = list_devices()[0]
    assert choose_device(first.name.strip()[:6].upper()).int_ptr == first.int_ptr
    with pytest.raises(DeviceError, match="no OpenCL device matches 'no-such-gpu'.*available"):
        choose_device("no-such-gpu")
    monkeypatch.setenv("MHTRACK_DEVICE", "no-such-gpu")
    with pytest.raises(DeviceError):
        choose_device(None)
    assert "none" in describe().splitlines()[-3]


def test_build_error_names_file_and_line(device):
    with pytest.raises(KernelBuildError) as info:
        device.build_file(FIXTURES / "bad_kernel.cl")
    err = info.value
    assert err.file.endswith("bad_kernel.cl") and err.line == 6
    assert "undeclared_name" in err.log
    assert str(err).startswith(f"{err.file}:{err.line}: ")
    assert err.log_path is not None and "undeclared_name" in err.log_path.read_text()


def test_build_error_in_the_shared_header_names_the_header(device, tmp_path):
    src = tmp_path / "uses_header.cl"
    src.write_text('#include "mhtrack.h"\n__kernel void k(__global float *c) { c[0] = MISSING_MACRO; }\n')
    with pytest.raises(KernelBuildError) as info:
        device.build_file(src)
    assert info.value.file.endswith("uses_header.cl") and info.value.line == 2


def test_missing_kernel_file_is_a_clear_error(device):
    with pytest.raises(KernelBuildError, match="no_such_kernel.cl.*cannot read"):
        device.program("no_such_kernel")


def test_programs_are_cached_per_defines(device):
    a = device.build_file(FIXTURES / "project_points.cl", {"DISTANCE_SCALE": 1.0})
    b = device.build_file(FIXTURES / "project_points.cl", {"DISTANCE_SCALE": 1.0})
    c = device.build_file(FIXTURES / "project_points.cl", {"DISTANCE_SCALE": 2.0})
    assert a is b and a is not c


@pytest.mark.parametrize("n_dist", [0, 5, 8, 12])
@pytest.mark.parametrize("n", [1, 997])
def test_header_projection_matches_numpy_camera(device, rng, n_dist, n):
    """The shared header's projection against the float64 camera model (itself checked against
    cv2.projectPoints), including points behind the camera; distance scaled by a -D define."""
    cam = random_camera(rng, n_dist=n_dist)
    pts = random_points(rng, n).astype(np.float32)
    prog = device.build_file(FIXTURES / "project_points.cl", {"DISTANCE_SCALE": 2.0})
    kernel = device.kernel_from(prog, "project_points")
    assert device.kernel_from(prog, "project_points") is kernel
    local = device.local_size_1d(kernel)
    bufs = [device.to_device(cam.packed()), device.to_device(pts)]
    out_px, out_front, out_dist = (np.empty((n, 2), np.float32), np.empty(n, np.int32),
                                   np.empty(n, np.float32))
    outs = [device.empty(a.nbytes) for a in (out_px, out_front, out_dist)]
    kernel(device.queue, (device.round_up(n, local),), (local,), *bufs, *outs, np.int32(n))
    for host, buf in zip((out_px, out_front, out_dist), outs):
        cl.enqueue_copy(device.queue, host, buf)
    ref, front = cam.project(pts.astype(np.float64))
    np.testing.assert_array_equal(out_front.astype(bool), front)
    near = front & (np.abs(ref - [cam.width / 2, cam.height / 2]) < 2 * cam.width).all(axis=1)
    np.testing.assert_allclose(out_px[near], ref[near], atol=2e-3 * cam.width, rtol=1e-4)
    assert np.isnan(out_px[~front]).all()
    np.testing.assert_allclose(out_dist, 2 * np.linalg.norm(pts - cam.centre, axis=1), rtol=1e-5)


SCALARS_KERNEL = """
__kernel void scaled(__global float *out, const int n, const float scale, const uint offset)
{
    const int i = get_global_id(0);
    if (i < n)
        out[i] = scale * (float)(i + offset);
}
__kernel void shifted(__global float *out, const float2 shift)
{
    out[get_global_id(0)] = shift.x + shift.y;
}
"""


def test_scalar_arguments_are_typed_from_the_kernel(device, tmp_path, rng):
    """Python numbers and numpy scalars of any width go to int, float and uint arguments; a value
    that does not fit its type is refused; a vector by value leaves the kernel untyped, working."""
    src = tmp_path / "scalars.cl"
    src.write_text(SCALARS_KERNEL)
    program = device.build_file(src)
    k = device.kernel_from(program, "scaled")
    n, scale, offset = 37, float(rng.uniform(0.5, 2)), int(rng.integers(1, 100))
    out = cl.Buffer(device.context, cl.mem_flags.READ_WRITE, 4 * 64)
    for args in ((n, scale, offset), (np.int64(n), np.float64(scale), np.int16(offset))):
        k(device.queue, (64,), None, out, *args)
        got = np.zeros(64, np.float32)
        cl.enqueue_copy(device.queue, got, out)
        np.testing.assert_array_equal(got[:n], np.float32(scale) * (np.arange(n) + offset).astype(np.float32))
    with pytest.raises(Exception):
        k.set_args(out, 1 << 40, scale, offset)
    vector = typed_kernel(program, "shifted")
    vector(device.queue, (4,), None, out, cl.cltypes.make_float2(1.5, 2.0))
    got = np.zeros(4, np.float32)
    cl.enqueue_copy(device.queue, got, out)
    np.testing.assert_array_equal(got, 3.5)


def test_local_sizes_respect_device_limits(device):
    kernel = device.kernel_from(device.build_file(FIXTURES / "project_points.cl", {"DISTANCE_SCALE": 1.0}),
                                "project_points")
    max_wg, multiple = device.kernel_work_group_size(kernel)
    for target in (1, 7, 64, 256, 100000):
        size = device.local_size_1d(kernel, target)
        assert 1 <= size <= min(max_wg, max(target, 1))
    x, y = device.local_size_2d(kernel, (64, 64))
    assert x * y <= max_wg
    assert device.round_up(997, 64) == 1024 and device.round_up(1024, 64) == 1024


def test_device_from_environment(monkeypatch):
    name = list_devices()[-1].name.strip()
    monkeypatch.setenv("MHTRACK_DEVICE", name)
    assert Device().info.name == name


def test_pool_buffers_grow_and_are_made_anew_smaller_when_far_too_large(device):
    from mhtrack.ops._pool import SHRINK_FACTOR, SHRINK_MIN_BYTES, BufferPool
    pool = BufferPool(device)
    big = pool.get("particles", 8 * SHRINK_MIN_BYTES)
    assert pool.get("particles", 8 * SHRINK_MIN_BYTES // SHRINK_FACTOR) is big  # a factor within: kept
    small = pool.get("particles", 4096)
    assert small is not big and small.size == 4096  # a lowered budget's frame: its memory goes back
    assert pool.get("particles", 64) is small  # small buffers are kept whatever the request
    assert pool.get("particles", 8192).size == 8192
