# Stool (assembled upside down): three legs screwed into the seat and a centre post inserted
# between them. The format of this file and of stool.sdf is in FORMAT.md beside them.
# footprint_radius [m]: circle about the part frame (horizontal) that placements keep apart;
#   it covers the part's outline plus ~15 mm for the gripper fingers.
# grip_width [m]: the width the fingers pinch at the grasp frame (free parts).
# rest_height [m]: height of the part frame above the table surface when the part rests upright.
name: stool
parts:
  - {name: seat, fixed: true, footprint_radius: 0.245, rest_height: 0.0}
  - {name: leg0, fixed: false, grip_width: 0.034, footprint_radius: 0.035, rest_height: 0.0}
  - {name: leg1, fixed: false, grip_width: 0.034, footprint_radius: 0.035, rest_height: 0.0}
  - {name: leg2, fixed: false, grip_width: 0.034, footprint_radius: 0.035, rest_height: 0.0}
  - {name: post, fixed: false, grip_width: 0.030, footprint_radius: 0.03, rest_height: 0.0}
# interchangeable: identical parts, labelled nearest the jig first when placed.
interchangeable:
  - [leg0, leg1, leg2]
connections:
  - {part: leg0, target: seat, action: screw, part_site: leg0-seat____conn_site1, target_site: seat-leg0____conn_site1}
  - {part: leg1, target: seat, action: screw, part_site: leg1-seat____conn_site2, target_site: seat-leg1____conn_site2}
  - {part: leg2, target: seat, action: screw, part_site: leg2-seat____conn_site3, target_site: seat-leg2____conn_site3}
  - {part: post, target: seat, action: insert, part_site: post-seat____conn_site4, target_site: seat-post____conn_site4}
