# A 30 x 8 m corridor as cluttered as the paper's Fig. 5 implies (its 40.1 s at 1.0 m/s average is about
# 40 m of path through 30 m): four baffles from alternate walls leave 2.5 m openings, so the way weaves,
# and seeded random boxes and cylinders fill the rest with gaps of at least 0.8 m (min_passage 0.9 m keeps
# start and goal connected for a wider disc). Interior x 0..30, y -4..4 (walls just outside).
name: clutter
bounds: [-0.5, -4.5, 30.5, 4.5]
start: [1.0, 0.0, 0.0]
goal: [29.0, 0.0, 0.0]
seed: 3
obstacles:
  - {type: wall, from: [-0.05, -4.05], to: [30.05, -4.05], thickness: 0.1, height: 1.0}
  - {type: wall, from: [-0.05, 4.05], to: [30.05, 4.05], thickness: 0.1, height: 1.0}
  - {type: wall, from: [-0.05, -4.05], to: [-0.05, 4.05], thickness: 0.1, height: 1.0}
  - {type: wall, from: [30.05, -4.05], to: [30.05, 4.05], thickness: 0.1, height: 1.0}
  # baffles: from the bottom wall up to y = 1.5, from the top wall down to y = -1.5, alternately
  - {type: wall, from: [6.0, -4.0], to: [6.0, 1.5], thickness: 0.15, height: 1.0}
  - {type: wall, from: [12.0, 4.0], to: [12.0, -1.5], thickness: 0.15, height: 1.0}
  - {type: wall, from: [18.0, -4.0], to: [18.0, 1.5], thickness: 0.15, height: 1.0}
  - {type: wall, from: [24.0, 4.0], to: [24.0, -1.5], thickness: 0.15, height: 1.0}
random:
  count: 90  # as many as the gaps allow: 56 are placed
  region: [2.0, -3.7, 28.0, 3.7]
  shapes: [box, cylinder]
  box_size: [0.3, 1.2]
  cylinder_radius: [0.15, 0.45]
  random_yaw: true
  height: 1.0
  clear_radius: 1.2
  min_gap: 0.8
  min_passage: 0.9
  max_tries: 3000
