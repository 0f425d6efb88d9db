#!/usr/bin/env bash
# Set up agile_nav on this machine, idempotently: a Python with ROS 2 Jazzy (a sourced Jazzy install,
# or .venv with the pinned PyPI wheels of requirements.txt), then `colcon build --symlink-install`.
# A second run on an unchanged tree only checks two stamps. Usage: scripts/setup.sh [--force]
set -euo pipefail
ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$ROOT"
FORCE=0; [ "${1:-}" = "--force" ] && FORCE=1
say() { echo "[setup] $*" >&2; }

find_python312() {
  if command -v python3.12 >/dev/null 2>&1 && python3.12 -c 'import sys' >/dev/null 2>&1; then
    command -v python3.12; return 0
  fi
  if command -v pyenv >/dev/null 2>&1; then  # a pyenv 3.12 beside another default version
    local v
    for v in $(pyenv versions --bare 2>/dev/null | grep -E '^3\.12(\.|$)' | sort -rV); do
      if [ -x "$(pyenv prefix "$v")/bin/python3.12" ]; then echo "$(pyenv prefix "$v")/bin/python3.12"; return 0; fi
    done
  fi
  return 1
}

hash_of() { cat "$@" 2>/dev/null | sha256sum | cut -d' ' -f1; }

if [ "${ROS_DISTRO:-}" = "jazzy" ] && python3 -c 'import rclpy' >/dev/null 2>&1; then
  PY=$(command -v python3)
  say "using the sourced ROS 2 Jazzy ($PY)"
  "$PY" -c 'import mujoco, pinocchio, casadi, proxsuite, cv2, kiss_icp, rosbags, nlopt' >/dev/null 2>&1 || {
    say "installing the non-ROS libraries for $PY (pip --user)"
    grep -v '^ros-jazzy-' requirements.txt | "$PY" -m pip install --user -q -r /dev/stdin; }
else
  PY312=$(find_python312) || {
    echo "agile_nav needs Python 3.12 (the ROS 2 Jazzy wheels exist for 3.12 only): install python3.12, or source a ROS 2 Jazzy install, and run this again." >&2
    exit 2; }
  if [ ! -x .venv/bin/python ] || ! .venv/bin/python -c 'import sys; assert sys.version_info[:2] == (3, 12)' 2>/dev/null; then
    say "creating .venv with $PY312"
    rm -rf .venv
    "$PY312" -m venv .venv
  fi
  touch .venv/COLCON_IGNORE
  want=$(hash_of requirements.txt)
  if [ "$FORCE" = 1 ] || [ "$(cat .venv/.requirements.sha 2>/dev/null)" != "$want" ]; then
    say "installing pinned requirements into .venv (cached by pip; first time takes a few minutes)"
    .venv/bin/python -m pip install -q --disable-pip-version-check -r requirements.txt
    echo "$want" > .venv/.requirements.sha
  fi
  PY="$ROOT/.venv/bin/python"
  export PATH="$ROOT/.venv/bin:$PATH"
fi

# colcon build only when what the install tree is made of has changed (sources are symlinked).
want=$( (hash_of setup.py setup.cfg package.xml resource/agile_nav; ls config config/worlds agile_nav 2>/dev/null; echo "$PY") | sha256sum | cut -d' ' -f1)
if [ "$FORCE" = 1 ] || [ "$(cat install/.agile_nav-build.sha 2>/dev/null)" != "$want" ] || [ ! -f install/agile_nav/share/ament_index/resource_index/packages/agile_nav ]; then
  say "colcon build --symlink-install"
  "$PY" -m colcon build --symlink-install --paths "$ROOT" --build-base build --install-base install \
      --event-handlers console_cohesion- summary- status- terminal_title- >log_build.txt 2>&1 || {
    cat log_build.txt >&2; rm -f log_build.txt; say "colcon build failed"; exit 1; }
  rm -f log_build.txt
  echo "$want" > install/.agile_nav-build.sha
fi
# tf2_msgs for /tf and /tf_static: a sourced Jazzy has it; for the PyPI wheels build it (best-effort:
# without it set-up still succeeds and the nodes run without TF, saying so once in their log).
if ! "$PY" -c 'import tf2_msgs.msg' >/dev/null 2>&1 || [ -d install/tf2_msgs ]; then
  if [ "${ROS_DISTRO:-}" = "jazzy" ]; then
    say "no TF: the sourced ROS 2 Jazzy has no tf2_msgs (apt install ros-jazzy-tf2-msgs)"
  else
    scripts/build_tf2_msgs.sh "$PY" || true
  fi
fi
# the nonlinear MPC's C code (casadi, built by the system compiler, cached in ~/.cache/agile_nav/nmpc):
# built now so a controller with mpc_kind nonlinear does not compile at start-up (best-effort: it builds
# on first use otherwise, and needs cc then)
if command -v cc >/dev/null 2>&1; then
  "$PY" -m agile_nav.control.nmpc >/dev/null 2>&1 || say "could not build the nonlinear MPC's code now (it builds on first use)"
else
  say "no C compiler (cc): mpc_kind nonlinear needs one (apt install gcc), or nmpc.compile none"
fi
say "ready: source scripts/env.sh, then scripts/ros2run agile_nav <executable>"
