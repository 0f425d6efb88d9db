# Seeded random tree trunks (cylinders) between a clear start and goal 14 m apart; gaps of at least 1.0 m.
name: forest
bounds: [-2.0, -7.0, 16.0, 7.0]
start: [0.0, 0.0, 0.0]
goal: [14.0, 0.0, 0.0]
seed: 7
obstacles: []
random:
  count: 60
  region: [1.0, -6.5, 13.0, 6.5]
  shapes: [cylinder]
  cylinder_radius: [0.1, 0.3]
  height: 2.0
  clear_radius: 1.2
  min_gap: 1.0
  min_passage: 1.0
