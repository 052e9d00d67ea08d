"""OpenCL device layer: device choice, program builds with the shared header, launch geometry.

Every kernel wrapper gets its context, queue and programs from a :class:`Device`. Programs are
built from ``kernels/<name>.cl`` with ``-I kernels/`` (for ``mhtrack.h``) and ``-D`` defines, and
cached per (source, defines). A build failure raises :class:`KernelBuildError` naming the ``.cl``
file, the line and the compiler's message; every build log is kept under :func:`build_log_dir`.
"""

from __future__ import annotations

import hashlib
import os
import re
import threading
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

# PoCL reads its cache location when the platform loads: set it before pyopencl is imported, to a
# folder we control, so cached kernel binaries survive between runs and never land somewhere odd.
_CACHE_ROOT = Path(os.environ.get("MHTRACK_CACHE_DIR", Path.home() / ".cache" / "mhtrack"))
os.environ.setdefault("POCL_CACHE_DIR", str(_CACHE_ROOT / "pocl"))

import numpy as np  # noqa: E402
import pyopencl as cl  # noqa: E402

ENV_DEVICE = "MHTRACK_DEVICE"


class DeviceError(RuntimeError):
    """No OpenCL device matches the request, or OpenCL is unusable on this machine."""


class KernelBuildError(RuntimeError):
    """A kernel failed to compile. ``file`` and ``line`` locate the first error."""

    def __init__(self, file: str, line: int | None, message: str, log: str, log_path: Path | None):
        self.file, self.line, self.compiler_message, self.log, self.log_path = (
            file, line, message, log, log_path)
        where = f"{file}:{line}" if line is not None else file
        text = f"{where}: {message}"
        if log_path is not None:
            text += f"\n(full build log: {log_path})"
        super().__init__(text)


def kernels_dir() -> Path:
    """Folder of the shipped ``.cl`` sources and the shared header ``mhtrack.h``."""
    return Path(str(resources.files("mhtrack.kernels")))


def build_log_dir() -> Path:
    """Folder where every program's build log is written (``$MHTRACK_CACHE_DIR/build-logs``)."""
    return _CACHE_ROOT / "build-logs"


@dataclass(frozen=True)
class DeviceInfo:
    platform: str
    name: str
    kind: str  # "GPU", "CPU", "ACCELERATOR" or "OTHER"
    version: str
    compute_units: int
    max_work_group_size: int
    max_work_item_sizes: tuple[int, ...]
    local_mem_bytes: int
    global_mem_bytes: int

    @property
    def label(self) -> str:
        return f"{self.platform} / {self.name}"


def _kind(device: cl.Device) -> str:
    t = device.type
    for flag, name in ((cl.device_type.GPU, "GPU"), (cl.device_type.CPU, "CPU"),
                       (cl.device_type.ACCELERATOR, "ACCELERATOR")):
        if t & flag:
            return name
    return "OTHER"


def _info(device: cl.Device) -> DeviceInfo:
    return DeviceInfo(
        platform=device.platform.name.strip(),
        name=device.name.strip(),
        kind=_kind(device),
        version=device.version.strip(),
        compute_units=int(device.max_compute_units),
        max_work_group_size=int(device.max_work_group_size),
        max_work_item_sizes=tuple(int(s) for s in device.max_work_item_sizes),
        local_mem_bytes=int(device.local_mem_size),
        global_mem_bytes=int(device.global_mem_size),
    )


def list_devices() -> list[cl.Device]:
    """All OpenCL devices of all platforms, in platform order. Empty when no ICD is installed."""
    try:
        platforms = cl.get_platforms()
    except cl.Error:
        return []
    devices = []
    for p in platforms:
        try:
            devices.extend(p.get_devices())
        except cl.Error:
            continue
    return devices


def choose_device(spec: str | None = None) -> cl.Device:
    """Pick an OpenCL device.

    ``spec`` (else ``$MHTRACK_DEVICE``, else ``"auto"``): ``auto`` prefers a GPU, then a PoCL CPU
    device, then any device; anything else is a case-insensitive substring of
    ``"<platform> / <device>"``. Raises :class:`DeviceError` listing what exists.
    """
    if spec is None or spec == "":
        spec = os.environ.get(ENV_DEVICE, "") or "auto"
    devices = list_devices()
    if not devices:
        raise DeviceError("no OpenCL platform found: install the project (it brings PoCL through "
                          "pocl-binary-distribution) or a GPU driver with an OpenCL ICD")
    if spec.strip().lower() == "auto":
        def rank(d: cl.Device) -> int:
            kind = _kind(d)
            if kind == "GPU":
                return 0
            if kind == "CPU" and "portable" in d.platform.name.lower():
                return 1
            return 2
        return sorted(devices, key=rank)[0]
    needle = spec.strip().lower()
    for d in devices:
        if needle in _info(d).label.lower():
            return d
    available = "; ".join(_info(d).label for d in devices)
    raise DeviceError(f"no OpenCL device matches {spec!r} (from the config's [device] name or "
                      f"${ENV_DEVICE}); available: {available}; or use 'auto'")


# Compilers report errors as "file:line:col: error: msg" (clang, NVIDIA) or, in PoCL's log,
# "error: file:line:col: msg".
_ERROR_LINES = (
    re.compile(r"^(?P<file>[^\n:]+?):(?P<line>\d+):(?:\d+:)?\s*(?:fatal )?error:\s*(?P<msg>.*)$", re.MULTILINE),
    re.compile(r"^(?:fatal )?error:\s*(?P<file>[^\n:]+?):(?P<line>\d+):(?:\d+:)?\s*(?P<msg>.*)$", re.MULTILINE),
)


def _first_error(log: str, default_file: str) -> tuple[str, int | None, str]:
    found = [m for pattern in _ERROR_LINES for m in [pattern.search(log)] if m is not None]
    if not found:
        lines = [ln for ln in log.splitlines() if ln.strip()]
        return default_file, None, lines[0] if lines else "build failed with an empty log"
    m = min(found, key=lambda m: m.start())
    return m.group("file"), int(m.group("line")), m.group("msg").strip()


def _define_options(defines: dict[str, object] | None) -> list[str]:
    opts = []
    for key, value in sorted((defines or {}).items()):
        if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", key):
            raise ValueError(f"invalid OpenCL macro name {key!r}")
        if isinstance(value, bool):
            value = int(value)
        if isinstance(value, float):
            opts.append(f"-D{key}={value!r}f")
        elif value is None:
            opts.append(f"-D{key}")
        else:
            opts.append(f"-D{key}={value}")
    return opts


# by-value argument types of the kernels, as clGetKernelArgInfo names them
_SCALAR_DTYPES = {"char": np.int8, "uchar": np.uint8, "short": np.int16, "ushort": np.uint16, "int": np.int32,
                  "uint": np.uint32, "long": np.int64, "ulong": np.uint64, "float": np.float32, "double": np.float64}
_SCALAR_DTYPES.update({f"unsigned {t[1:]}": d for t, d in _SCALAR_DTYPES.items() if t.startswith("u")})


def typed_kernel(program: cl.Program, kernel_name: str) -> cl.Kernel:
    """A new instance of kernel ``kernel_name`` whose scalar arguments have their types from the
    kernel's argument info, so that pyopencl packs them itself: untyped, pyopencl 2026.1 took
    13-25 us per scalar argument on PoCL (a frame set sets a few hundred), typed 2 us for eight.
    Arguments are then checked: a value that does not fit its type raises. Without argument info
    (a driver may not keep it) or with a vector or struct passed by value, the kernel stays untyped."""
    kernel = cl.Kernel(program, kernel_name)
    info, private = cl.kernel_arg_info, cl.kernel_arg_address_qualifier.PRIVATE
    dtypes = []
    try:
        for i in range(kernel.num_args):
            if kernel.get_arg_info(i, info.ADDRESS_QUALIFIER) != private:
                dtypes.append(None)  # a buffer or local memory
                continue
            dtype = _SCALAR_DTYPES.get(kernel.get_arg_info(i, info.TYPE_NAME).strip())
            if dtype is None:
                return kernel
            dtypes.append(dtype)
    except cl.Error:
        return kernel
    kernel.set_scalar_arg_dtypes(dtypes)
    return kernel


class Device:
    """An OpenCL context and in-order queue on one device, with a program cache.

    Wrappers call :meth:`program` for a built program and :meth:`local_size_1d` /
    :meth:`local_size_2d` for work-group sizes that respect the kernel's and the device's limits.
    """

    def __init__(self, spec: str | None = None, profiling: bool = False):
        self.cl_device = choose_device(spec)
        self.info = _info(self.cl_device)
        self.context = cl.Context([self.cl_device])
        props = cl.command_queue_properties.PROFILING_ENABLE if profiling else 0
        self.queue = cl.CommandQueue(self.context, self.cl_device, properties=props)
        self._programs: dict[tuple[str, tuple[str, ...]], cl.Program] = {}
        self._kernels: dict[tuple[int, str], cl.Kernel] = {}
        self._lock = threading.Lock()

    @property
    def is_gpu(self) -> bool:
        return self.info.kind == "GPU"

    def program(self, name: str, defines: dict[str, object] | None = None) -> cl.Program:
        """The built program ``kernels/<name>.cl`` with the given ``-D`` defines (cached)."""
        return self.build_file(kernels_dir() / f"{name}.cl", defines)

    def kernel(self, name: str, kernel_name: str, defines: dict[str, object] | None = None) -> cl.Kernel:
        """Kernel ``kernel_name`` of ``kernels/<name>.cl`` (cached: one instance per device, program
        and defines; set its arguments at each call)."""
        return self.kernel_from(self.program(name, defines), kernel_name)

    def kernel_from(self, program: cl.Program, kernel_name: str) -> cl.Kernel:
        """A cached kernel instance of a built program (:func:`typed_kernel`)."""
        key = (program.int_ptr, kernel_name)
        kernel = self._kernels.get(key)
        if kernel is None:
            kernel = self._kernels[key] = typed_kernel(program, kernel_name)
        return kernel

    def build_file(self, path: str | Path, defines: dict[str, object] | None = None) -> cl.Program:
        """Build any ``.cl`` file with the shared header on the include path (cached)."""
        path = Path(path).resolve()
        try:
            body = path.read_text(encoding="utf-8")
        except OSError as exc:
            raise KernelBuildError(str(path), None, f"cannot read kernel source: {exc}", "", None) from exc
        # The #line directive makes the compiler report errors against the real file name.
        source = f'#line 1 "{path}"\n{body}'
        # the argument info types the kernels' scalar arguments (typed_kernel)
        options = tuple(["-I", str(kernels_dir()), "-cl-std=CL1.2", "-cl-kernel-arg-info", *_define_options(defines)])
        key = (hashlib.sha256(source.encode()).hexdigest(), options)
        with self._lock:
            program = self._programs.get(key)
            if program is None:
                program = self._build(path, source, options)
                self._programs[key] = program
        return program

    def _build(self, path: Path, source: str, options: tuple[str, ...]) -> cl.Program:
        program = cl.Program(self.context, source)
        log_dir = build_log_dir()
        log_path = log_dir / f"{path.stem}-{hashlib.sha1(' '.join(options).encode()).hexdigest()[:10]}.log"
        try:
            program.build(options=list(options))
        except cl.RuntimeError as exc:
            log = self._log(program) or str(exc)
            log_path = self._write_log(log_path, path, options, log)
            file, line, msg = _first_error(log, str(path))
            raise KernelBuildError(file, line, msg, log, log_path) from None
        self._write_log(log_path, path, options, self._log(program))
        return program

    def _log(self, program: cl.Program) -> str:
        try:
            return program.get_build_info(self.cl_device, cl.program_build_info.LOG) or ""
        except cl.Error:
            return ""

    @staticmethod
    def _write_log(log_path: Path, path: Path, options: tuple[str, ...], log: str) -> Path | None:
        try:
            log_path.parent.mkdir(parents=True, exist_ok=True)
            log_path.write_text(f"# {path}\n# options: {' '.join(options)}\n{log}", encoding="utf-8")
            return log_path
        except OSError:
            return None

    def kernel_work_group_size(self, kernel: cl.Kernel) -> tuple[int, int]:
        """(max work-group size, preferred multiple) for ``kernel`` on this device."""
        info = cl.kernel_work_group_info
        max_wg = int(kernel.get_work_group_info(info.WORK_GROUP_SIZE, self.cl_device))
        multiple = int(kernel.get_work_group_info(info.PREFERRED_WORK_GROUP_SIZE_MULTIPLE, self.cl_device))
        return max(1, max_wg), max(1, multiple)

    def local_size_1d(self, kernel: cl.Kernel, target: int = 256) -> int:
        """A 1-D work-group size: ``target`` capped by the kernel's limit, a multiple of its
        preferred multiple where possible."""
        max_wg, multiple = self.kernel_work_group_size(kernel)
        size = min(target, max_wg, self.info.max_work_item_sizes[0])
        if size >= multiple:
            size -= size % multiple
        return max(1, size)

    def local_size_2d(self, kernel: cl.Kernel, target: tuple[int, int] = (16, 16)) -> tuple[int, int]:
        """A 2-D work-group size (x, y) no larger than ``target`` within the kernel's limit."""
        max_wg, _ = self.kernel_work_group_size(kernel)
        x, y = min(target[0], self.info.max_work_item_sizes[0]), min(target[1], self.info.max_work_item_sizes[1])
        while x * y > max_wg:
            if y >= x and y > 1:
                y //= 2
            else:
                x = max(1, x // 2)
        return x, y

    @staticmethod
    def round_up(n: int, multiple: int) -> int:
        """Smallest multiple of ``multiple`` that is >= n (global sizes must be multiples of local)."""
        return ((int(n) + multiple - 1) // multiple) * multiple

    def to_device(self, array: np.ndarray) -> cl.Buffer:
        """Copy a C-contiguous host array into a new read-write device buffer."""
        array = np.ascontiguousarray(array)
        mf = cl.mem_flags
        return cl.Buffer(self.context, mf.READ_WRITE | mf.COPY_HOST_PTR, hostbuf=array)

    def empty(self, nbytes: int) -> cl.Buffer:
        """A new uninitialised read-write device buffer of ``nbytes`` (at least 1)."""
        return cl.Buffer(self.context, cl.mem_flags.READ_WRITE, size=max(1, int(nbytes)))


_default: Device | None = None


def configured_device(name: str) -> Device:
    """A new device for a configuration's ``[device] name``: ``auto`` leaves the choice to
    ``$MHTRACK_DEVICE``, then to :func:`choose_device`'s ``auto``; any other name is matched as
    given."""
    return Device(None if name == "auto" else name)


def default_device() -> Device:
    """The process-wide device chosen by ``$MHTRACK_DEVICE`` (or ``auto``), made on first use."""
    global _default
    if _default is None:
        _default = Device()
    return _default


def describe() -> str:
    """Text for ``mhtrack info``: every platform and device, and the one mhtrack would use."""
    lines = []
    devices = list_devices()
    if not devices:
        return "No OpenCL platform found."
    by_platform: dict[str, list[DeviceInfo]] = {}
    for d in devices:
        i = _info(d)
        by_platform.setdefault(i.platform, []).append(i)
    for platform, infos in by_platform.items():
        lines.append(f"Platform: {platform}")
        for i in infos:
            lines.append(f"  [{i.kind}] {i.name}")
            lines.append(f"      {i.version}; {i.compute_units} compute units; "
                         f"max work-group {i.max_work_group_size}, work-item sizes {list(i.max_work_item_sizes)}; "
                         f"local memory {i.local_mem_bytes // 1024} KiB; "
                         f"global memory {i.global_mem_bytes / 2**30:.1f} GiB")
    spec = os.environ.get(ENV_DEVICE, "") or "auto"
    try:
        chosen = _info(choose_device(spec))
        lines.append(f"mhtrack would use: {chosen.label} ({ENV_DEVICE}={spec})")
    except DeviceError as exc:
        lines.append(f"mhtrack would use: none ({exc})")
    lines.append(f"Kernel cache (POCL_CACHE_DIR): {os.environ.get('POCL_CACHE_DIR')}")
    lines.append(f"Build logs: {build_log_dir()}")
    return "\n".join(lines)
