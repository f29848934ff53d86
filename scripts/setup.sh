#!/usr/bin/env bash
# One-step, idempotent setup for ddpp-bench on a fresh machine.
#   - creates .venv/ at the repository root,
#   - installs torch (CPU build torch==2.13.0 unless an NVIDIA driver is present),
#   - installs this package in editable mode with its test extras,
#   - installs Mesa's software Vulkan driver (lavapipe >= 24.3, from bookworm-backports on
#     Debian 12) only when SAPIEN cannot find a rendering device.
# Re-running it does only what is still missing.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="$ROOT/.venv"
PY="$VENV/bin/python"
CPU_TORCH="torch==2.13.0"

say() { echo "[setup] $*"; }
die() { echo "[setup] ERROR: $*" >&2; exit 1; }

# --- Python and the virtual environment -------------------------------------------------
PYTHON="${PYTHON:-python3}"
command -v "$PYTHON" >/dev/null || die "no '$PYTHON' on PATH; install Python >= 3.10 (Debian: apt-get install python3 python3-venv)"
"$PYTHON" -c 'import sys; sys.exit(0 if sys.version_info >= (3, 10) else 1)' \
  || die "Python >= 3.10 is needed, found $("$PYTHON" --version 2>&1)"
if [ ! -x "$PY" ]; then
  say "creating virtual environment $VENV"
  "$PYTHON" -m venv "$VENV" || die "could not create a venv (Debian: apt-get install python3-venv)"
fi

# --- torch first, so the package's range is already satisfied --------------------------
if ! "$PY" -c 'import torch' 2>/dev/null; then
  if command -v nvidia-smi >/dev/null && nvidia-smi -L >/dev/null 2>&1; then
    say "NVIDIA driver found: installing a CUDA build of torch"
    "$PY" -m pip install -q torch
  else
    say "no CUDA device: installing the CPU build $CPU_TORCH"
    "$PY" -m pip install -q "$CPU_TORCH"
  fi
else
  say "torch already installed: $("$PY" -c 'import torch; print(torch.__version__)')"
fi

# --- the package (editable, with test extras); redone only when pyproject.toml changes ---
STAMP="$VENV/.ddpp_bench_installed"
WANT="$(sha256sum "$ROOT/pyproject.toml" | cut -d' ' -f1)"
if [ "$(cat "$STAMP" 2>/dev/null || true)" != "$WANT" ]; then
  say "installing ddpp-bench (editable, [test])"
  "$PY" -m pip install -q -e "$ROOT[test]"
  echo "$WANT" > "$STAMP"
else
  say "ddpp-bench already installed for this pyproject.toml"
fi

# --- rendering: only install lavapipe when SAPIEN finds no device ------------------------
export XDG_RUNTIME_DIR="${XDG_RUNTIME_DIR:-/tmp/runtime-$(id -u)}"
mkdir -p "$XDG_RUNTIME_DIR" && chmod 700 "$XDG_RUNTIME_DIR"
can_render() { "$PY" "$ROOT/scripts/check_render.py" >/dev/null 2>&1; }

if can_render; then
  say "SAPIEN renders on this machine"
else
  say "SAPIEN found no rendering device: installing Mesa's software Vulkan driver (lavapipe)"
  [ -r /etc/os-release ] && . /etc/os-release || die "unknown OS (no /etc/os-release); install a Vulkan driver with Mesa >= 24.3 by hand"
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  case "${ID:-}:${VERSION_CODENAME:-}" in
    debian:bookworm)
      if ! grep -rqs "bookworm-backports" /etc/apt/sources.list /etc/apt/sources.list.d/; then
        say "adding the bookworm-backports suite"
        echo "deb http://deb.debian.org/debian bookworm-backports main" \
          | $SUDO tee /etc/apt/sources.list.d/bookworm-backports.list >/dev/null
      fi
      $SUDO apt-get update -q
      DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -q -t bookworm-backports \
        mesa-vulkan-drivers libvulkan1
      ;;
    debian:*|ubuntu:*)
      $SUDO apt-get update -q
      DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -q mesa-vulkan-drivers libvulkan1
      ;;
    *)
      die "cannot install a Vulkan driver on ${PRETTY_NAME:-this OS}; install Mesa >= 24.3 (lavapipe) or a GPU driver"
      ;;
  esac
  can_render || die "SAPIEN still finds no rendering device. Mesa >= 24.3 is needed; installed: $(dpkg-query -W -f='${Version}' mesa-vulkan-drivers 2>/dev/null || echo none). Details: $("$PY" "$ROOT/scripts/check_render.py" 2>&1 | tail -n 3)"
  say "SAPIEN renders with lavapipe now"
fi
say "done: activate with 'source .venv/bin/activate'"
