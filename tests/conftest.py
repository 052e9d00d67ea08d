"""Shared fixtures. The PoCL kernel cache lives inside the checkout unless the caller set one."""

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
os.environ.setdefault("POCL_CACHE_DIR", str(REPO / ".cache" / "pocl"))
os.environ.setdefault("MHTRACK_CACHE_DIR", str(REPO / ".cache" / "mhtrack"))

FIXTURES = Path(__file__).resolve().parent / "fixtures"


def shared_data_dir() -> Path:
    """``$MHTRACK_SHARED_DATA``, else ``../shared/data`` beside the checkout."""
    return Path(os.environ.get("MHTRACK_SHARED_DATA", REPO.parent / "shared" / "data"))


@pytest.fixture(scope="session")
def shared_data():
    """Path of the external data sets; skips the test, saying why, when they are absent."""
    root = shared_data_dir()
    if not root.is_dir():
        pytest.skip(f"external data not found at {root} (set MHTRACK_SHARED_DATA to its folder)")
    return root


@pytest.fixture(scope="session")
def device():
    """The OpenCL device the tests run on (``$MHTRACK_DEVICE`` or auto; PoCL on CI)."""
    from mhtrack.device import Device
    return Device()


@pytest.fixture
def rng(request):
    """A numpy Generator seeded from the test's name, so each test has its own fixed inputs."""
    import zlib

    import numpy as np
    return np.random.default_rng(zlib.crc32(request.node.nodeid.encode()))
