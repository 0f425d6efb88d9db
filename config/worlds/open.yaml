# Flat floor, no obstacles: for control tests and benchmarks.
name: open
bounds: [-5.0, -10.0, 25.0, 10.0]
start: [0.0, 0.0, 0.0]
goal: [10.0, 0.0, 0.0]
seed: 0
obstacles: []
