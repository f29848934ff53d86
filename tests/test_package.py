"""The package as a user installs it: a wheel carries the robot, the reference table and the
console script, and the tasks build from it alone, outside the checkout."""

import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    wheels, target = tmp_path_factory.mktemp("wheels"), tmp_path_factory.mktemp("site")
    subprocess.run([sys.executable, "-m", "pip", "wheel", str(REPO), "--no-deps", "--no-build-isolation", "-q",
                    "-w", str(wheels)], check=True, capture_output=True)
    (wheel,) = wheels.glob("ddpp_bench-*.whl")
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--target", str(target), str(wheel)],
                   check=True, capture_output=True)
    return wheel, target


def test_the_wheel_carries_the_robot_and_the_reference_table(installed):
    names = set(zipfile.ZipFile(installed[0]).namelist())
    for name in ("ddpp_bench/assets/nextage/nextage.urdf", "ddpp_bench/data/reference_returns.csv"):
        assert name in names
    assert (installed[1] / "bin" / "ddpp-bench").is_file()


@pytest.mark.slow
def test_flipcloth_builds_from_the_installed_wheel(installed, tmp_path):
    # Run from an empty folder, the installed copy first on the path: nothing of the checkout is seen.
    code = ("import ddpp_bench, gymnasium as gym, ddpp_bench.tasks\n"
            "from ddpp_bench.reference_table import load_reference\n"
            "print(ddpp_bench.__file__)\n"
            "assert load_reference()[('FlipCloth-v0', 'random')]\n"
            "env = gym.make('FlipCloth-v0', obs_mode='rgb', num_envs=1, compile_cloth=False)\n"
            "obs, _ = env.reset(seed=0)\n"
            "print(tuple(obs['sensor_data']['head_camera']['rgb'].shape))\n"
            "env.close()\n")
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=600,
                         env=os.environ | {"PYTHONPATH": str(installed[1])})
    assert out.returncode == 0, out.stderr[-3000:]
    location, shape = out.stdout.strip().splitlines()[-2:]
    assert location.startswith(str(installed[1])), location
    assert shape == "(1, 84, 84, 3)"
