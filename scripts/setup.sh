#!/usr/bin/env bash
# Idempotent set-up: a .venv with the pinned stack of requirements.txt (ROS 2 Jazzy rclpy + Fast DDS
# and common_interfaces from PyPI wheels, numpy, scipy, OpenCV, onnxruntime, open3d, cvxpy, rosbags,
# rerun, evo, the test tools). Re-running it only reinstalls when requirements.txt changed.
# Source it (`. scripts/setup.sh`) to get the venv activated in your shell.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
PYTHON="${PYTHON:-python3}"
VENV="$ROOT/.venv"

# open3d's wheel links the system libusb-1.0 (Debian/Ubuntu package libusb-1.0-0).
if ! ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    echo "setup: installing libusb-1.0-0 (needed by open3d)"
    (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libusb-1.0-0) >/dev/null
  else
    echo "setup: WARNING: libusb-1.0 is missing and cannot be installed here; open3d will not import." >&2
    echo "       Install it with: sudo apt-get install libusb-1.0-0" >&2
  fi
fi

# The rerun screenshot (out/rerun.png) of a headless machine needs a virtual X server and Mesa's software
# Vulkan (lavapipe); without them the demo says so and skips that one picture.
if ! command -v Xvfb >/dev/null || ! ls /usr/share/vulkan/icd.d/lvp_icd*.json >/dev/null 2>&1; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    echo "setup: installing xvfb and mesa-vulkan-drivers (the rerun screenshot's virtual display)"
    (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends \
      xvfb mesa-vulkan-drivers) >/dev/null || echo "setup: could not install them; out/rerun.png will be skipped" >&2
  fi
fi

if [ ! -x "$VENV/bin/python" ]; then
  echo "setup: creating $VENV with $("$PYTHON" --version)"
  "$PYTHON" -m venv "$VENV"
fi
STAMP="$VENV/.osiris-requirements"
WANT="$(sha256sum "$ROOT/requirements.txt" | cut -d' ' -f1)"
if [ "$(cat "$STAMP" 2>/dev/null || true)" != "$WANT" ]; then
  echo "setup: installing pinned requirements (a few minutes the first time)"
  "$VENV/bin/python" -m pip install --quiet --upgrade pip
  "$VENV/bin/python" -m pip install --quiet -r "$ROOT/requirements.txt"
  echo "$WANT" > "$STAMP"
fi
if [ "${OSIRIS_TRAIN:-0}" = 1 ]; then
  TRAIN_STAMP="$VENV/.osiris-requirements-train"
  TRAIN_WANT="$(sha256sum "$ROOT/requirements-train.txt" | cut -d' ' -f1)"
  if [ "$(cat "$TRAIN_STAMP" 2>/dev/null || true)" != "$TRAIN_WANT" ]; then
    echo "setup: installing the optional training stack (requirements-train.txt: CPU torch, onnx)"
    "$VENV/bin/python" -m pip install --quiet -r "$ROOT/requirements-train.txt"
    echo "$TRAIN_WANT" > "$TRAIN_STAMP"
  fi
fi
"$VENV/bin/python" -c "import rclpy, open3d, cv2, cvxpy, rosbags" \
  || { echo "setup: the venv does not import the core stack; see the errors above" >&2; exit 1; }

# Our processes stay on this machine unless the caller says otherwise.
export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
export FASTRTPS_DEFAULT_PROFILES_FILE="${FASTRTPS_DEFAULT_PROFILES_FILE:-$ROOT/config/fastdds_localhost.xml}"
export ROS_LOG_DIR="${ROS_LOG_DIR:-$ROOT/build/ros_log}"
export PATH="$VENV/bin:$PATH"
export PYTHONPATH="$ROOT${PYTHONPATH:+:$PYTHONPATH}"
echo "setup: ready ($("$VENV/bin/python" --version), venv $VENV)"
