import os

import pytest
import torch

# Renders run on lavapipe on CI: torch's threads and llvmpipe's fight over 2 cores otherwise.
torch.set_num_threads(1)
os.environ.setdefault("XDG_RUNTIME_DIR", f"/tmp/runtime-{os.getuid()}")
os.makedirs(os.environ["XDG_RUNTIME_DIR"], mode=0o700, exist_ok=True)


def pytest_collection_modifyitems(config, items):
    if torch.cuda.is_available():
        return
    skip_gpu = pytest.mark.skip(reason="needs a CUDA device (ManiSkill's GPU backend); none found")
    for item in items:
        if "gpu" in item.keywords:
            item.add_marker(skip_gpu)
