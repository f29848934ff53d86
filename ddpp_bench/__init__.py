"""ddpp-bench: ManiSkill3 tasks and agents for Deep Dynamic Policy Programming (IROS 2017)."""

import os

# SAPIEN's renderer wants a runtime dir; headless machines and CI often have none.
if not os.environ.get("XDG_RUNTIME_DIR"):
    _runtime = f"/tmp/runtime-{os.getuid()}"
    os.makedirs(_runtime, mode=0o700, exist_ok=True)
    os.environ["XDG_RUNTIME_DIR"] = _runtime

__version__ = "0.1.0"
