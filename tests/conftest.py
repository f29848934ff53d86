import os

import pytest
import torch

# Renders run on lavapipe on CI: torch's threads and llvmpipe's fight over 2 cores otherwise.
torch.set_num_threads(1)
os.environ.setdefault("XDG_RUNTIME_DIR", f"/tmp/runtime-{os.getuid()}")
os.makedirs(os.environ["XDG_RUNTIME_DIR"], mode=0o700, exist_ok=True)


@pytest.fixture(autouse=True)
def one_torch_thread():
    """Every test starts on one torch thread: a run trained in-process sets its own count (the
    machine's cores), which would otherwise carry into the next tests of this worker, two
    workers of two threads each then fighting over two cores."""
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(1)


def pytest_collection_modifyitems(config, items):
    """Tests marked gpu need a CUDA device; those also marked gpu_sim need ManiSkill's GPU
    simulation, hence PhysX's GPU library, which SAPIEN otherwise downloads at first use."""
    from ddpp_bench.task_env import physx_gpu_library

    if not torch.cuda.is_available():
        reason = "needs a CUDA device; none found"
    elif not physx_gpu_library().exists():
        reason = f"needs ManiSkill's GPU simulation: PhysX's GPU library is not at {physx_gpu_library()}"
    else:
        return
    for item in items:
        if "gpu_sim" in item.keywords or ("gpu" in item.keywords and not torch.cuda.is_available()):
            item.add_marker(pytest.mark.skip(reason=reason))
