# Identified by `identify` (agile_nav/eval/identify.py) from closed-loop trials of the controller
# (setup a63b3ff8e3: robot {"torque_limit": null, "controller_overrides": {}, "state_source": null}).
# ellipse: least squares on per-direction safe speeds (rms residual 0.145 m/s, inscribed scale 0.838), shrunk inside every measured safe speed;
# ellipse margin = measured p99 ripple 0.180 - constraint margin.
# h_s: inscribed fit through [(2.5, 0.0), (1.0, 1.5), (0.5, 3.0), (0.25, 4.5)] (|v| m/s, w rad/s).
# w_max: 1.637 rad/s = min(highest yaw rate safe on the spot 4.5 (the grid's top: a lower bound), what h_s allows at rest).
planner:
  ros__parameters:
    nto_v_mx: 1.952
    nto_v_my: 1.195
    nto_ellipse_margin: 0.15
    nto_w_max: 1.637
controller:
  ros__parameters:
    reference:
      v_max_x: 1.952
      v_max_y: 1.195
      w_max: 1.637
    safety:
      l1: 1.0
      ltheta: 2.3333
      threshold: 6.25
