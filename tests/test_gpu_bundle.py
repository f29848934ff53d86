"""The offline GPU machine's bundle (scripts/gpu_bundle.py) and check (scripts/gpu_check.sh):
the wheels fit beside the working tree, pip installs them offline for CPython 3.12 as their
RECORDs say, every import they need is in them or on that machine, and the check's stages fit
its 7 minutes."""

import base64
import csv
import hashlib
import re
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "scripts"))
import gpu_bundle  # noqa: E402

TRAVEL_LIMIT = 60 * 2**20  # bundle + working tree: what one device call may carry, with a margin


def test_check_stages_fit_seven_minutes():
    limits = [int(m) for m in re.findall(r"^stage \w+ (\d+) ", (REPO / "scripts/gpu_check.sh").read_text(), re.M)]
    assert len(limits) >= 10 and sum(limits) <= 7 * 60


@pytest.mark.parametrize("settings, message", [({"DEVICE": "tpu"}, "DEVICE must be cuda or cpu, not 'tpu'"),
                                               ({"LIMIT_SCALE": "1.5"}, "LIMIT_SCALE must be a positive integer"),
                                               ({"LIMIT_SCALE": "0"}, "LIMIT_SCALE must be a positive integer")])
def test_check_refuses_bad_settings_before_it_writes(tmp_path, settings, message):
    done = subprocess.run(["bash", str(REPO / "scripts/gpu_check.sh")], capture_output=True, text=True, timeout=60,
                          env={"PATH": "/usr/bin:/bin", "RESULTS": str(tmp_path / "out")} | settings)
    assert done.returncode == 2 and message in done.stderr
    assert not (tmp_path / "out").exists()


def test_every_stage_and_the_warm_up_get_a_row_when_nothing_can_run(tmp_path):
    """No bundle and an interpreter that fails: each stage FAILs fast with its row, install naming
    what is missing, and the check still ends with its summary."""
    done = subprocess.run(["bash", str(REPO / "scripts/gpu_check.sh")], capture_output=True, text=True, timeout=120,
                          env={"PATH": "/usr/bin:/bin", "PY": "/bin/false", "BUNDLE": str(tmp_path / "none"),
                               "DEVICE": "cpu", "RESULTS": str(tmp_path / "out")})
    assert done.returncode == 0 and "=== summary" in done.stdout
    rows = {row.split(",")[0]: row.split(",")[1] for row in (tmp_path / "out/check.csv").read_text().splitlines()[1:]}
    stages = re.findall(r"^stage (\w+) \d+ ", (REPO / "scripts/gpu_check.sh").read_text(), re.M)
    assert list(rows) == [*stages[:6], "cloth_warmup", *stages[6:]]
    assert set(rows.values()) <= {"FAIL", "SKIP"} and rows["install"] == rows["cloth_warmup"] == "FAIL"
    assert f"no bundle at {tmp_path / 'none'}" in (tmp_path / "out/check.csv").read_text()


def test_the_stand_in_takes_only_what_the_image_holds():
    """scripts/gpu_rehearsal.sh installs these beside the bundle: none may be one the GPU image lacks
    (what the check adds by hand, CHECK_USES_FROM_IMAGE, included), and the roots' requirements
    that the image holds (torch, numpy) are found."""
    printed = subprocess.run([sys.executable, str(REPO / "scripts/gpu_bundle.py"), "--image-packages"], check=True,
                             capture_output=True, text=True, timeout=60).stdout.split()
    assert set(map(canonicalize_name, printed)) <= gpu_bundle.THERE
    assert {"torch", "numpy", "pytest"} | gpu_bundle.CHECK_USES_FROM_IMAGE <= set(printed)


# The tests below download the bundle from PyPI (~40 s): the full tier only.
@pytest.fixture(scope="module")
def bundle(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("bundle") / "whl"
    subprocess.run([sys.executable, str(REPO / "scripts/gpu_bundle.py"), "--out", str(out)], check=True,
                   capture_output=True, timeout=600)
    return out


def working_tree_bytes() -> int:
    files = subprocess.run(["git", "ls-files", "-co", "--exclude-standard", "-z"], cwd=REPO, check=True,
                           capture_output=True).stdout.decode().split("\0")
    return sum((REPO / f).stat().st_size for f in files if f and (REPO / f).is_file())


@pytest.mark.slow
def test_bundle_fits_beside_the_working_tree(bundle):
    wheels = sum(w.stat().st_size for w in bundle.glob("*.whl"))
    assert wheels + working_tree_bytes() < TRAVEL_LIMIT, f"{wheels / 2**20:.1f} MiB of wheels"


@pytest.mark.slow
def test_pip_installs_the_bundle_offline_for_python_312_byte_for_byte(bundle, tmp_path):
    """As the check installs it (--no-index --no-deps --target): every wheel resolves, and every
    file lands as its RECORD's hash says, so pip inflated the LZMA members."""
    platforms = [arg for p in gpu_bundle.PLATFORMS for arg in ("--platform", p)]
    site = tmp_path / "site"
    done = subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-index", "--no-deps", "--no-compile",
                           "--find-links", str(bundle), "--python-version", "3.12", "--implementation", "cp",
                           "--only-binary=:all:", *platforms, "--target", str(site),
                           "-r", str(bundle / "requirements.txt")], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    wanted = {canonicalize_name(line.split("==")[0]) for line in (bundle / "requirements.txt").read_text().split()}
    assert {w.name.split("-")[0] for w in bundle.glob("*.whl")} and len(list(bundle.glob("*.whl"))) == len(wanted)
    records = list(site.glob("*.dist-info/RECORD"))
    assert len(records) == len(wanted)
    checked = 0
    for record in records:
        for path, digest, _ in csv.reader(record.read_text().splitlines()):
            if digest and not path.startswith("../"):  # console scripts land outside a --target's site
                algo, _, expected = digest.partition("=")
                got = base64.urlsafe_b64encode(hashlib.new(algo, (site / path).read_bytes()).digest()).rstrip(b"=")
                assert got.decode() == expected, path
                checked += 1
    assert checked > 1000


def wheel_metadata(wheel: Path) -> str:
    with zipfile.ZipFile(wheel) as z:
        return z.read(next(n for n in z.namelist() if n.endswith(".dist-info/METADATA"))).decode()


@pytest.mark.slow
def test_every_requirement_is_bundled_there_or_never_loaded(bundle):
    bundled = {canonicalize_name(w.name.split("-")[0]) for w in bundle.glob("*.whl")}
    for wheel in bundle.glob("*.whl"):
        for line in re.findall(r"^Requires-Dist: (.+)$", wheel_metadata(wheel), re.M):
            req = Requirement(line)
            if req.marker is not None and not req.marker.evaluate(gpu_bundle.TARGET_ENV | {"extra": ""}):
                continue
            name = canonicalize_name(req.name)
            assert name in bundled | gpu_bundle.THERE | set(gpu_bundle.NOT_LOADED), f"{wheel.name} needs {line}"


@pytest.mark.slow
def test_trimmed_wheels_keep_every_module(bundle):
    for name, prefixes in gpu_bundle.TRIM.items():
        (wheel,) = [w for w in bundle.glob("*.whl") if canonicalize_name(w.name.split("-")[0]) == name]
        with zipfile.ZipFile(wheel) as z:
            names = z.namelist()
            record = z.read(next(n for n in names if n.endswith(".dist-info/RECORD"))).decode()
        dropped = [n for n in names if any(n.startswith(p) for p in prefixes) and not n.endswith(".py")]
        assert not dropped, dropped[:3]
        assert {row.split(",")[0] for row in record.splitlines() if row} == {n for n in names if not n.endswith("/")}
    ms = [w for w in bundle.glob("mani_skill-*.whl")][0]
    assert "mani_skill/utils/scene_builder/replicacad/scene_builder.py" in zipfile.ZipFile(ms).namelist()
