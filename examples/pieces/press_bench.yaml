# A one-legged bench whose leg is pressed on (the action `press` of examples/press_basis.yaml).
# footprint_radius [m]: circle about the part frame (horizontal) that placements keep apart;
#   it covers the part's outline plus ~15 mm for the gripper fingers.
# grip_width [m]: the width the fingers pinch at the grasp frame (free parts).
# rest_height [m]: height of the part frame above the table surface when the part rests upright.
# Sites: '<A>-<B>,<angles>,conn_site<N>' with each ',' written '__'; no angles = any rotation.
name: press_bench
parts:
  - {name: top, fixed: true, footprint_radius: 0.33, rest_height: 0.0}
  - {name: leg0, fixed: false, grip_width: 0.034, footprint_radius: 0.035, rest_height: 0.0}
connections:
  - {part: leg0, target: top, action: press, part_site: leg0-top____conn_site1, target_site: top-leg0____conn_site1}
