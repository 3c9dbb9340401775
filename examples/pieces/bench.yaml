# A one-legged bench (the shipped table's top and leg0, its leg screwed in): an example piece.
# footprint_radius [m]: circle about the part frame (horizontal) that placements keep apart;
#   it covers the part's outline plus ~15 mm for the gripper fingers.
# grip_width [m]: the width the fingers pinch at the grasp frame (free parts).
# rest_height [m]: height of the part frame above the table surface when the part rests upright.
# Sites: '<A>-<B>,<angles>,conn_site<N>' with each ',' written '__'; no angles = any rotation.
name: bench
parts:
  - {name: top, fixed: true, footprint_radius: 0.33, rest_height: 0.0}
  - {name: leg0, fixed: false, grip_width: 0.034, footprint_radius: 0.035, rest_height: 0.0}
connections:
  - {part: leg0, target: top, action: screw, part_site: leg0-top____conn_site1, target_site: top-leg0____conn_site1}
