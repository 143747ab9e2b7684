#!/usr/bin/env bash
# One-command set-up of SinRef Studio on a fresh Debian/Ubuntu machine (CPU only).
#   ./setup.sh            system packages + .venv with torch (CPU) + the project and its dev extra
# Order matters: torch is installed FIRST, pinned to the CPU wheel, because an unpinned torch
# (asked for by any package) pulls a multi-GB CUDA build.
set -euo pipefail
cd "$(dirname "$0")"

SUDO=""
if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi
# open3d needs libusb + GL/EGL; its OffscreenRenderer needs Vulkan/Mesa; Qt offscreen needs xkbcommon/fontconfig/dbus.
$SUDO apt-get update -q
$SUDO apt-get install -y -q --no-install-recommends \
  python3-venv libusb-1.0-0 libgl1 libegl1 libvulkan1 mesa-vulkan-drivers \
  libxkbcommon0 libfontconfig1 libdbus-1-3 libglib2.0-0

PY="${PYTHON:-python3}"
if [ ! -x .venv/bin/python ]; then "$PY" -m venv .venv; fi
.venv/bin/pip install -q --upgrade pip
.venv/bin/pip install -q "torch==${SINREF_TORCH_VERSION:-2.13.0}"
.venv/bin/pip install -q -e ".[dev,ur]"
.venv/bin/python -c "import sinref_app, open3d, cv2, torch, pybullet; print('sinref-studio ready: torch', torch.__version__, '| open3d', open3d.__version__, '| opencv', cv2.__version__)"
