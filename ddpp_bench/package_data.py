"""Files shipped inside the package: the NEXTAGE model (``assets/nextage/``) and the reference
returns (``data/reference_returns.csv``). They are found through importlib.resources, so an
install from a wheel loads them as a checkout does."""

from __future__ import annotations

from importlib.resources import files
from pathlib import Path


def package_file(*parts: str) -> Path:
    """The path of a file shipped in ddpp_bench (SAPIEN and pytorch_kinematics load by path, so
    the package must be installed as files, not imported from a zip)."""
    path = Path(str(files("ddpp_bench").joinpath(*parts)))
    if not path.is_file():
        raise FileNotFoundError(f"ddpp_bench's data file {'/'.join(parts)} is missing ({path}): "
                                "the install is incomplete; reinstall ddpp-bench")
    return path
