# sim node: the MuJoCo simulator (agile_nav/nodes/sim_node.py SimNodeConfig + agile_nav/sim/simulator.py
# SimConfig). The dataclass defaults are the values this package runs with; every parameter, its default
# and its description:
#     ros2 run agile_nav sim --list-params
# This file holds only what a deployment changes from them (nothing here; scripts/demo.sh passes
# world:=<name> and lockstep:=true on the command line).
sim:
  ros__parameters: {}
