import os
from pathlib import Path

import pytest
import warp as wp

wp.config.log_level = wp.LOG_WARNING


def _devices():
    wp.init()
    devices = ["cpu"]
    if wp.is_cuda_available():
        devices.append("cuda:0")
    return devices


@pytest.fixture(params=_devices())
def device(request):
    """Every device test runs on the CPU, and on CUDA where one is present."""
    return request.param


@pytest.fixture(scope="session")
def shared_meshes() -> Path:
    """The folder of public test meshes named by FLOWTEX_TEST_MESHES; skips the test when unset."""
    folder = os.environ.get("FLOWTEX_TEST_MESHES")
    if not folder:
        pytest.skip("FLOWTEX_TEST_MESHES is not set (point it at ../shared/meshes)")
    path = Path(folder)
    if not path.is_dir():
        pytest.skip(f"FLOWTEX_TEST_MESHES={folder} is not a folder")
    return path
