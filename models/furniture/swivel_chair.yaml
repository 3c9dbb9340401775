# Swivel chair: the metadata swivel_chair.sdf cannot hold.
# footprint_radius [m]: circle about the part frame (horizontal) that placements keep apart;
#   it covers the part's outline plus ~15 mm for the gripper fingers.
# grip_width [m]: the width the fingers pinch at the grasp frame (free parts).
# rest_height [m]: height of the part frame above the table surface when the part rests upright.
# Sites: '<A>-<B>,<angles>,conn_site<N>' with each ',' written '__' and the angles [deg] '_'.
name: swivel_chair
parts:
  - {name: base, fixed: true, footprint_radius: 0.17, rest_height: 0.0}
  - {name: column, fixed: false, grip_width: 0.030, footprint_radius: 0.03, rest_height: 0.0}
  - {name: seat, fixed: false, grip_width: 0.012, footprint_radius: 0.19, rest_height: 0.0}
connections:
  - part: column
    target: base
    action: insert
    part_site: column-base__0_90_180_270__conn_site1
    target_site: base-column__0_90_180_270__conn_site1
  - part: seat
    target: column
    action: insert
    part_site: seat-column__0_90_180_270__conn_site2
    target_site: column-seat__0_90_180_270__conn_site2
