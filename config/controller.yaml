# controller node: the locomotion controller, SRB MPC + whole-body QP (agile_nav/control/controller.py
# ControllerConfig, with its nested mpc.*, wbc.*, reference.* and safety.* settings, and
# ControllerNodeConfig in agile_nav/nodes/controller_node.py). The dataclass defaults are the values this
# package runs with; every parameter, its default and its description:
#     ros2 run agile_nav controller --list-params
# This file holds only what a deployment changes from them (nothing here). Nested parameters nest, e.g.
#     mpc:
#       horizon: 12        # on the command line: -p mpc.horizon:=12
# The in-process harness (agile_nav/eval/harness.py) reads this file too.
controller:
  ros__parameters: {}
