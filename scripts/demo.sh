#!/usr/bin/env bash
# The main job: a closed-loop navigation mission through the whole ROS graph (sim, controller,
# odometry, mapping, planner, recorder; each with `ros2 run agile_nav <node>`), recorded to a bag,
# then `report` with the paper's Table I metrics and figures. Sets itself up first.
#   scripts/demo.sh [--world corridor|doorway|forest|open|rooms|narrow_door|clutter|FILE.yaml] [--goal X Y YAW]
#                   [--start X Y YAW] [--state-source odometry|ground_truth] [--controller-state estimator|ground_truth]
#                   [--planner full|search-only|no-yaw] [--known-map] [--realtime] [--timeout SIM_S] [--out DIR]
#                   [--two-hosts [--netem "delay 5ms loss 1%"]] [--link-faults "topics=/points,/imu drop=0.01 delay=0.005"]
#                   [--fault-host planning|robot|both]   (two network namespaces joined by a veth pair: README, Two computers)
set -euo pipefail
ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
"$ROOT/scripts/setup.sh"
# shellcheck disable=SC1091
source "$ROOT/scripts/env.sh"
exec python -m agile_nav.eval.mission "$@"
