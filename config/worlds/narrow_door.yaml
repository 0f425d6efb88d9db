# The doorway scene (config/worlds/doorway.yaml, the paper's Fig. 6) with a 0.55 m door: narrower than the
# robot's 0.5 m length plus its margins sideways, so a 0.5 x 0.3 m robot must cross it facing through it
# (yaw about -pi/2 or pi/2 at the door). The goal (9, -2, 0) lies behind the wall; the room is closed.
name: narrow_door
bounds: [-2.0, -4.0, 11.0, 2.0]
start: [0.0, 0.0, 0.0]
goal: [9.0, -2.0, 0.0]
seed: 0
obstacles:
  # the dividing wall at y = -1: x -1.9 .. 4.225, door 4.225 .. 4.775, then 4.775 .. 10.9
  - {type: box, center: [1.1625, -1.0], size: [6.125, 0.1], yaw: 0.0, height: 1.0}
  - {type: box, center: [7.8375, -1.0], size: [6.125, 0.1], yaw: 0.0, height: 1.0}
  # room walls, just inside the bounds
  - {type: wall, from: [-1.9, -3.9], to: [10.9, -3.9], thickness: 0.1, height: 1.0}
  - {type: wall, from: [-1.9, 1.9], to: [10.9, 1.9], thickness: 0.1, height: 1.0}
  - {type: wall, from: [-1.9, -3.9], to: [-1.9, 1.9], thickness: 0.1, height: 1.0}
  - {type: wall, from: [10.9, -3.9], to: [10.9, 1.9], thickness: 0.1, height: 1.0}
