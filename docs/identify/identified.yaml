# Identified by `identify` (agile_nav/eval/identify.py) from closed-loop trials of the controller
# (setup a63b3ff8e3: robot {"torque_limit": null, "controller_overrides": {}, "state_source": null}).
# ellipse: least squares on per-direction safe speeds (rms residual 0.145 m/s, inscribed scale 0.838);
# ellipse margin = measured p99 ripple 0.151 - constraint margin.
# h_s: inscribed fit through [(2.5, 0.0), (1.0, 1.5), (0.5, 3.0), (0.25, 4.5)] (|v| m/s, w rad/s).
# w_max: the highest yaw rate tried was still safe on the spot (a lower bound).
planner:
  ros__parameters:
    nto_v_mx: 2.328
    nto_v_my: 1.425
    nto_ellipse_margin: 0.121
    nto_w_max: 4.5
controller:
  ros__parameters:
    reference:
      v_max_x: 2.328
      v_max_y: 1.425
      w_max: 4.5
    safety:
      l1: 1.0
      ltheta: 2.3333
      threshold: 6.25
