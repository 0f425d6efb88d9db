# The paper's Fig. 5: a 30 m x 8 m walled corridor cluttered with seeded random obstacles.
# Interior x 0..30, y -4..4 (walls 0.1 m thick just outside it). Every random obstacle keeps 1.3 m from
# all others and from the walls, so each gap is wide enough for a 0.5 x 0.3 m robot at 1.5 m/s.
name: corridor
bounds: [-0.5, -4.5, 30.5, 4.5]
start: [1.0, 0.0, 0.0]
goal: [29.0, 0.0, 0.0]
seed: 1
obstacles:
  - {type: wall, from: [-0.05, -4.05], to: [30.05, -4.05], thickness: 0.1, height: 1.0}
  - {type: wall, from: [-0.05, 4.05], to: [30.05, 4.05], thickness: 0.1, height: 1.0}
  - {type: wall, from: [-0.05, -4.05], to: [-0.05, 4.05], thickness: 0.1, height: 1.0}
  - {type: wall, from: [30.05, -4.05], to: [30.05, 4.05], thickness: 0.1, height: 1.0}
random:
  count: 30
  region: [3.0, -3.6, 27.0, 3.6]
  shapes: [box, cylinder]
  box_size: [0.4, 1.2]
  cylinder_radius: [0.2, 0.5]
  random_yaw: true
  height: 1.0
  clear_radius: 1.5
  min_gap: 1.3
  min_passage: 1.3
