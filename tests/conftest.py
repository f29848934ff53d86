import os
from pathlib import Path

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


# The files whose tests take longest (`pytest --durations=60` on 2 cores), in that order. `make
# test` hands whole files to its workers in collection order (`--dist loadfile
# --no-loadscope-reorder`), so these start first. xdist's default order, by test count, started
# them last, and they ran alone at the end while the other worker idled. A file missing here only
# starts later; a name that is no longer a file stops the suite (below).
LONGEST_FIRST = ("test_run.py", "test_ray_sweep.py", "test_deep_exploration.py", "test_gpu_bundle.py",
                 "test_agents_training.py", "test_bad_input.py", "test_diagnosis.py", "test_flip_cloth.py",
                 "test_planar_reach.py", "test_tune.py")


def start_longest_files_first(items):
    missing = [name for name in LONGEST_FIRST if not (Path(__file__).parent / name).is_file()]
    if missing:
        raise pytest.UsageError(f"conftest.LONGEST_FIRST names test files that do not exist: {missing}")
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: the rest keep their order


def pytest_collection_modifyitems(config, items):
    """Longest files first (above). Tests marked gpu need a CUDA device; those also marked
    gpu_sim need ManiSkill's GPU simulation, hence PhysX's GPU library, which SAPIEN otherwise
    downloads at first use."""
    from ddpp_bench.task_env import physx_gpu_library

    start_longest_files_first(items)

    if not torch.cuda.is_available():
        reason = "needs a CUDA device; none found"
    elif not physx_gpu_library().exists():
        reason = f"needs ManiSkill's GPU simulation: PhysX's GPU library is not at {physx_gpu_library()}"
    else:
        return
    for item in items:
        if "gpu_sim" in item.keywords or ("gpu" in item.keywords and not torch.cuda.is_available()):
            item.add_marker(pytest.mark.skip(reason=reason))
