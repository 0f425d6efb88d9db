# Four 4 x 6 m rooms in a row (an office corridor of rooms), each wall with one door, the doors offset
# from each other: 0.8 m near the bottom, 0.65 m near the top, 0.55 m near the bottom. The 0.55 m door is
# narrower than the 0.5 x 0.3 m robot's length with margins, so it must be crossed facing through it.
# Interior x 0..16, y -3..3.
name: rooms
bounds: [-0.5, -3.5, 16.5, 3.5]
start: [1.0, 0.0, 0.0]
goal: [15.0, 0.5, 0.0]
seed: 0
obstacles:
  # outer walls
  - {type: wall, from: [-0.05, -3.05], to: [16.05, -3.05], thickness: 0.1, height: 1.0}
  - {type: wall, from: [-0.05, 3.05], to: [16.05, 3.05], thickness: 0.1, height: 1.0}
  - {type: wall, from: [-0.05, -3.05], to: [-0.05, 3.05], thickness: 0.1, height: 1.0}
  - {type: wall, from: [16.05, -3.05], to: [16.05, 3.05], thickness: 0.1, height: 1.0}
  # x = 4: door 0.8 m, y -2.2 .. -1.4
  - {type: box, center: [4.0, -2.65], size: [0.1, 0.9], yaw: 0.0, height: 1.0}
  - {type: box, center: [4.0, 0.8], size: [0.1, 4.4], yaw: 0.0, height: 1.0}
  # x = 8: door 0.65 m, y 1.5 .. 2.15
  - {type: box, center: [8.0, -0.75], size: [0.1, 4.5], yaw: 0.0, height: 1.0}
  - {type: box, center: [8.0, 2.575], size: [0.1, 0.85], yaw: 0.0, height: 1.0}
  # x = 12: door 0.55 m, y -1.8 .. -1.25
  - {type: box, center: [12.0, -2.4], size: [0.1, 1.2], yaw: 0.0, height: 1.0}
  - {type: box, center: [12.0, 0.875], size: [0.1, 4.25], yaw: 0.0, height: 1.0}
