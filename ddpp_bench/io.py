"""Atomic file writes and run provenance (git commit, package versions, device)."""

from __future__ import annotations

import csv
import errno
import fcntl
import hashlib
import io
import json
import os
import platform
import stat
import subprocess
import tempfile
from contextlib import contextmanager
from importlib import metadata
from pathlib import Path
from typing import Any, Iterable, Iterator


REPO_ROOT = Path(__file__).resolve().parent.parent


class WriteError(SystemExit):
    """A file that cannot be written (read-only folder, full disk, ...): one line naming it."""

    def __init__(self, path: Path, err: OSError):
        reason = err.strerror or str(err)
        super().__init__(f"cannot write {path}: {reason}" + (f" ({errno.errorcode[err.errno]})" if err.errno else ""))


@contextmanager
def writing(path: Path) -> Iterator[None]:
    """Turn an OSError raised while writing ``path`` into a WriteError naming it."""
    try:
        yield
    except OSError as err:
        raise WriteError(path, err) from None


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write via a temp file in the same folder + fsync + rename: readers never see half a file,
    and a failed write leaves the old file as it was. Mode 0644, as other tools' files."""
    path = Path(path)
    with writing(path):
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
        try:
            with os.fdopen(fd, "wb") as f:
                os.fchmod(f.fileno(), 0o644)  # mkstemp's 0600 otherwise
                f.write(data)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, path)
        except BaseException:
            if os.path.exists(tmp):
                os.unlink(tmp)
            raise


def atomic_write_text(path: Path, text: str) -> None:
    atomic_write_bytes(path, text.encode())


def atomic_write_json(path: Path, obj: Any) -> None:
    atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=True, default=str) + "\n")


def atomic_write_csv(path: Path, rows: Iterable[dict], fieldnames: list[str]) -> None:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=fieldnames, lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow(row)
    atomic_write_text(path, buf.getvalue())


def not_a_file(path: Path) -> str | None:
    """What ``path`` is when it exists and is no regular file (a folder, a pipe, a device: reading
    one may never end), else None."""
    try:
        mode = os.stat(path).st_mode
    except OSError:
        return None
    if stat.S_ISREG(mode):
        return None
    return ("a folder" if stat.S_ISDIR(mode) else "a named pipe" if stat.S_ISFIFO(mode)
            else "a device" if stat.S_ISCHR(mode) or stat.S_ISBLK(mode) else "a socket" if stat.S_ISSOCK(mode)
            else "not a regular file")


def check_file(path: Path) -> None:
    """Refuse (an OSError naming the file, which the CLIs print in one line) to read what is not
    a regular file."""
    if kind := not_a_file(path):
        raise OSError(errno.EINVAL, f"is {kind}, not a file", str(path))


def check_output_file(path: Path) -> None:
    """Refuse (SystemExit naming it) an output path that exists as something other than a file."""
    if kind := not_a_file(path):
        raise SystemExit(f"{path} is {kind}; name a file to write")


def check_replaceable(path: Path, rows: Iterable[dict], key: Iterable[str]) -> None:
    """Refuse (SystemExit naming the file) to replace a table holding rows, by ``key``, that are
    not among ``rows``: a command only rewrites what it computed, so a narrower rerun (fewer
    tasks, another runs folder) never deletes published rows."""
    path, key = Path(path), tuple(key)
    check_output_file(path)
    if not path.exists():
        return
    if missing := [k for k in key if k not in (read_csv_header(path) or [])]:
        raise SystemExit(f"{path} exists and is not a readable table of this command's kind (no {', '.join(missing)} "
                         "column); write elsewhere or remove it")
    computed = {tuple(str(row.get(k, "")) for k in key) for row in rows}
    try:
        others = [row for row in read_csv(path) if tuple(row.get(k) or "" for k in key) not in computed]
    except (OSError, UnicodeDecodeError, csv.Error) as err:
        raise SystemExit(f"{path} exists and is not a readable table ({err}); write elsewhere or remove it") from None
    if others:
        first = ", ".join(f"{k}={others[0].get(k)}" for k in key)
        raise SystemExit(f"{path} holds {len(others)} row(s) this command did not compute (the first: {first}); "
                         "write elsewhere (--out) or remove the file to replace it")


def check_own_table(path: Path, fieldnames: list[str], force: bool = False) -> None:
    """Refuse (SystemExit naming the file) to replace an existing file unless it is a table of
    this kind (its header is ``fieldnames``) or ``force``: a command overwrites only its own
    outputs, never a file that it did not write."""
    path = Path(path)
    check_output_file(path)
    if force or not path.exists():
        return
    if read_csv_header(path) != list(fieldnames):
        raise SystemExit(f"{path} exists and is not this command's table (its first line is not "
                         f"{','.join(fieldnames)}); write elsewhere, remove it, or pass --force to replace it")


def read_csv_header(path: Path) -> list[str] | None:
    """A CSV file's first line as column names; None if it is not a readable text table."""
    try:
        check_file(path)
        with open(path, newline="") as f:
            return next(csv.reader(f), None)
    except (OSError, UnicodeDecodeError, csv.Error):
        return None


def read_csv(path: Path, missing_ok: bool = False) -> list[dict[str, str]]:
    """A CSV table's rows; with ``missing_ok``, none for a file that does not exist (a table a
    command appends to)."""
    if missing_ok and not Path(path).exists():
        return []
    check_file(path)
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def code_state(root: Path = REPO_ROOT) -> dict[str, Any]:
    """The code this process runs: ``commit`` (short hash; "unknown" outside a git checkout),
    ``dirty`` (a tracked file outside results/ differs from it: results written there, e.g. a
    tuning study's database, do not change the code that made a run; runs/ is ignored) and
    ``diff_sha256`` (of that difference, "" when clean), which tells two dirty trees apart."""
    unknown = {"commit": "unknown", "dirty": False, "diff_sha256": ""}
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=root, capture_output=True, text=True,
                              timeout=10)
        if head.returncode != 0:
            return unknown
        diff = subprocess.run(["git", "diff", "HEAD", "--binary", "--", ".", ":(exclude)results"], cwd=root,
                              capture_output=True, timeout=30)
    except (OSError, subprocess.SubprocessError):
        return unknown
    dirty = diff.returncode != 0 or bool(diff.stdout)
    return {"commit": head.stdout.strip(), "dirty": dirty,
            "diff_sha256": hashlib.sha256(diff.stdout).hexdigest() if dirty else ""}


def commit_label(state: dict[str, Any]) -> str:
    """A code state (code_state's, or a run's recorded start) as one word: its commit, with
    "-dirty" for uncommitted code."""
    return state["commit"] + ("-dirty" if state["dirty"] else "")


def git_commit(root: Path = REPO_ROOT) -> str:
    """The code's commit, with "-dirty" for uncommitted code (see code_state)."""
    return commit_label(code_state(root))


def publishes(out_root: Path, root: Path = REPO_ROOT) -> bool:
    """Whether runs under ``out_root`` land in this checkout's published archive, results/."""
    archive, target = (root / "results").resolve(), Path(out_root).resolve()
    return target == archive or archive in target.parents


def package_versions() -> dict[str, str]:
    versions = {"python": platform.python_version()}
    for name in ("ddpp-bench", "mani-skill", "sapien", "torch", "gymnasium", "pytorch-kinematics", "tyro", "numpy"):
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = "not installed"
    return versions


@contextmanager
def exclusive_lock(path: Path, held_by: str) -> Iterator[None]:
    """Hold ``path`` locked (released when the process ends, however it ends); if another
    process holds it, stop with ``held_by`` and the path."""
    with writing(path):
        path.parent.mkdir(parents=True, exist_ok=True)
        handle = open(path, "w")
    with handle:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise SystemExit(f"{held_by} (it holds {path}); wait for it to end or stop it first") from None
        yield
