#!/usr/bin/env bash
# Build the tf2_msgs interface package (TFMessage only, scripts/tf2_msgs) into install/ with PyPI's
# rosidl generators and ament_cmake, for a .venv of PyPI ROS 2 wheels (which ship no tf2_msgs).
# Cached on the hash of its sources, the build wheels and the Python; best-effort: exit 1 on failure,
# and scripts/setup.sh goes on without TF. Usage: scripts/build_tf2_msgs.sh PYTHON
set -uo pipefail
ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$ROOT"
PY=$1
VENV=$(cd "$(dirname "$PY")/.." && pwd)
say() { echo "[setup] $*" >&2; }
want=$( (cat scripts/tf2_msgs/package.xml scripts/tf2_msgs/CMakeLists.txt scripts/tf2_msgs/msg/*.msg requirements-tf2.txt; echo "$PY") | sha256sum | cut -d' ' -f1)
if [ "$(cat install/.tf2_msgs-build.sha 2>/dev/null)" = "$want" ] && [ -f install/tf2_msgs/share/tf2_msgs/msg/TFMessage.json ]; then
  exit 0
fi
command -v cmake >/dev/null && { command -v c++ >/dev/null || command -v g++ >/dev/null; } || {
  say "no TF: building tf2_msgs needs cmake and a C++ compiler"; exit 1; }
if [ "$(cat "$VENV/.tf2-requirements.sha" 2>/dev/null)" != "$(sha256sum < requirements-tf2.txt)" ]; then
  say "installing the rosidl / ament_cmake build wheels for tf2_msgs"
  "$PY" -m pip install -q --disable-pip-version-check -r requirements-tf2.txt || { say "no TF: build wheels not installed"; exit 1; }
  sha256sum < requirements-tf2.txt > "$VENV/.tf2-requirements.sha"
fi
# The wheels' CMake exports name their build machine's include dirs; point them at this Python's.
pyinc=$("$PY" -c 'import sysconfig; print(sysconfig.get_paths()["include"])')
npinc=$("$PY" -c 'import numpy; print(numpy.get_include())')
grep -rlE '/opt/python/cp312-cp312/' "$VENV/share" --include='*.cmake' 2>/dev/null | xargs -r sed -i \
  -e "s#/opt/python/cp312-cp312/include/python3.12#$pyinc#g" \
  -e "s#/opt/python/cp312-cp312/lib/python3.12/site-packages/numpy/_core/include#$npinc#g"
say "building tf2_msgs (about 15 s)"
# built from a copy: scripts/tf2_msgs has a COLCON_IGNORE so that a workspace build never shadows a real tf2_msgs
rm -rf build/tf2_msgs build/tf2_msgs_src install/tf2_msgs
mkdir -p build/tf2_msgs_src && cp -r scripts/tf2_msgs/package.xml scripts/tf2_msgs/CMakeLists.txt scripts/tf2_msgs/msg build/tf2_msgs_src/
AMENT_PREFIX_PATH="$VENV${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}" CMAKE_PREFIX_PATH="$VENV" \
  "$PY" -m colcon build --paths build/tf2_msgs_src --build-base build --install-base install \
    --event-handlers console_cohesion- summary- status- terminal_title- \
    --cmake-args -DPython3_EXECUTABLE="$PY" -DBUILD_TESTING=OFF >log_tf2_build.txt 2>&1 || {
  tail -20 log_tf2_build.txt >&2; rm -f log_tf2_build.txt; rm -rf install/tf2_msgs
  say "no TF: the tf2_msgs build failed (the nodes run without /tf)"; exit 1; }
rm -f log_tf2_build.txt
[ -f install/tf2_msgs/share/tf2_msgs/msg/TFMessage.json ] || { say "no TF: the tf2_msgs build installed nothing"; exit 1; }
echo "$want" > install/.tf2_msgs-build.sha
