# The paper's Fig. 6: the goal (9, -2, 0) lies behind a wall parallel to the start heading (+x); the only
# way through is a 0.8 m door centred at x = 4.5, so a 0.5 x 0.3 m robot must cross it sideways (yaw 0,
# 0.15 m to spare each side) or turn through it. The room is closed so the robot cannot walk around.
name: doorway
bounds: [-2.0, -4.0, 11.0, 2.0]
start: [0.0, 0.0, 0.0]
goal: [9.0, -2.0, 0.0]
seed: 0
obstacles:
  # the dividing wall at y = -1: x -1.9 .. 4.1, door 4.1 .. 4.9, then 4.9 .. 10.9
  - {type: box, center: [1.1, -1.0], size: [6.0, 0.1], yaw: 0.0, height: 1.0}
  - {type: box, center: [7.9, -1.0], size: [6.0, 0.1], yaw: 0.0, height: 1.0}
  # room walls, just inside the bounds
  - {type: wall, from: [-1.9, -3.9], to: [10.9, -3.9], thickness: 0.1, height: 1.0}
  - {type: wall, from: [-1.9, 1.9], to: [10.9, 1.9], thickness: 0.1, height: 1.0}
  - {type: wall, from: [-1.9, -3.9], to: [-1.9, 1.9], thickness: 0.1, height: 1.0}
  - {type: wall, from: [10.9, -3.9], to: [10.9, 1.9], thickness: 0.1, height: 1.0}
