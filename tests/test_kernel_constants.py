"""Constants that the kernels and their host wrappers share are the same number on both sides:
each is parsed from its ``#define`` in ``kernels/`` and compared with the host's definition."""

import re

import pytest

from conftest import REPO
from mhtrack import camera
from mhtrack.ops import bgsub, likelihood, occupancy, pom, project, tvl1

DEFINE = re.compile(r"^#define\s+(\w+)\s+([-+0-9.eEf]+)\b", re.M)


def _defines(name: str) -> dict[str, float]:
    text = (REPO / "kernels" / name).read_text()
    return {k: float(v.rstrip("f")) for k, v in DEFINE.findall(text)}


@pytest.mark.parametrize("kernel_file, define, host_value", [
    ("mhtrack.h", "MHT_CAMERA_FLOATS", camera.PACKED_FLOATS),
    ("mhtrack.h", "MHT_REGION_BEHIND", project.REGION_BEHIND),
    ("mhtrack.h", "MHT_REGION_OUTSIDE", project.REGION_OUTSIDE),
    ("mhtrack.h", "MHT_NEAR_M", project.NEAR_M),
    ("bgsub.cl", "PLANES_PER_MODE", bgsub.PLANES_PER_MODE),
    ("bgsub.cl", "FOREGROUND_VALUE", bgsub.FOREGROUND),
    ("bgsub.cl", "SHADOW_VALUE", bgsub.SHADOW),
    ("occupancy.cl", "FOREGROUND_VALUE", bgsub.FOREGROUND),
    ("occupancy.cl", "CHUNK", occupancy.CHUNK),
    ("likelihood.cl", "TILE_INTS", likelihood.TILE_INTS),
    ("tvl1.cl", "HALO", tvl1.HALO),
    ("tvl1.cl", "VEC", tvl1.VEC),
    ("pom.cl", "Q_MIN", pom.Q_MIN),
    ("pom.cl", "CHUNK", pom.CHUNK),
])
def test_kernel_and_host_agree(kernel_file, define, host_value):
    defines = _defines(kernel_file)
    assert define in defines, f"kernels/{kernel_file} defines no {define}"
    assert defines[define] == pytest.approx(host_value), f"kernels/{kernel_file}: {define}"
