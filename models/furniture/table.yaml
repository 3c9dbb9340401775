# Table (assembled upside down): the metadata table.sdf cannot hold.
# footprint_radius [m]: circle about the part frame (horizontal) that placements keep apart;
#   it covers the part's outline plus ~15 mm for the gripper fingers.
# grip_width [m]: the width the fingers pinch at the grasp frame (free parts).
# rest_height [m]: height of the part frame above the table surface when the part rests upright.
# Sites: '<A>-<B>,<angles>,conn_site<N>' with each ',' written '__'; no angles = any rotation.
name: table
parts:
  - {name: top, fixed: true, footprint_radius: 0.33, rest_height: 0.0}
  - {name: leg0, fixed: false, grip_width: 0.034, footprint_radius: 0.035, rest_height: 0.0}
  - {name: leg1, fixed: false, grip_width: 0.034, footprint_radius: 0.035, rest_height: 0.0}
  - {name: leg2, fixed: false, grip_width: 0.034, footprint_radius: 0.035, rest_height: 0.0}
  - {name: leg3, fixed: false, grip_width: 0.034, footprint_radius: 0.035, rest_height: 0.0}
# interchangeable: identical parts, labelled nearest the jig first when placed.
interchangeable:
  - [leg0, leg1, leg2, leg3]
connections:
  - {part: leg0, target: top, action: screw, part_site: leg0-top____conn_site1, target_site: top-leg0____conn_site1}
  - {part: leg1, target: top, action: screw, part_site: leg1-top____conn_site2, target_site: top-leg1____conn_site2}
  - {part: leg2, target: top, action: screw, part_site: leg2-top____conn_site3, target_site: top-leg2____conn_site3}
  - {part: leg3, target: top, action: screw, part_site: leg3-top____conn_site4, target_site: top-leg3____conn_site4}
