# Rethink Robotics' Baxter, from example-robot-data (BSD licence). The schema is
# ccb.models.robot.RobotDescription; lengths [m], angles [rad], gains as their units say.
name: baxter
model: package://example-robot-data/robots/baxter_description/urdf/baxter.urdf
base_frame: base
# The pedestal mesh hangs below `base`: its lowest point stands on the floor.
base_pose: {xyz: [0.0, 0.0, 0.9241799712181091], rpy: [0.0, 0.0, 0.0]}
gravity: false                   # off: stands in for Baxter's own gravity compensation
freeze: {head_pan: 0.0}          # the head is not used
# Convex hulls of the torso and the pedestal fill the space in front of the chest where the
# arms really pass; the head's collision cylinders (MoveIt's) reach well beyond the head.
body_links: [torso, pedestal, head, collision_head_link_1, collision_head_link_2]
arms:
  - name: right
    joints: [right_s0, right_s1, right_e0, right_e1, right_w0, right_w1, right_w2]
    gripper_frame: right_gripper   # between the fingertips: z out, y along the fingers
    fingers:
      joints: [r_gripper_l_finger_joint, r_gripper_r_finger_joint]
      signs: [1.0, -1.0]           # the URDF's mimic: (+w, -w)
      open: 0.020833
      closed: 0.0
      gap_closed: 0.0065           # the fingertips are 6.5 mm apart closed, 48 mm open
      kp: 200.0
      kd: 10.0
    neutral: [0.0, -0.55, 0.0, 0.75, 0.0, 1.26, 0.0]   # Rethink's "untuck" pose
    kp: 400.0
    kd: 40.0
    workspace:
      work_table_x: 0.66
      work_table_height: 0.76
      work_table_size: [0.8, 1.8]
      placement:
        # The right gripper reaches these top-down (measured by IK at 0.9-1.07 m above
        # the floor).
        x: [0.45, 0.75]
        y: [-0.75, -0.10]
        reach_center: [0.0, -0.3]
        reach_radius: 0.80
        yaw: [-3.141592653589793, 3.141592653589793]
        jig_x: [0.59, 0.60]
        jig_y: [-0.22, -0.18]
        jig_yaw: [-0.05, 0.05]
        clearance: 0.03
        max_tries: 2000
  - name: left
    joints: [left_s0, left_s1, left_e0, left_e1, left_w0, left_w1, left_w2]
    gripper_frame: left_gripper
    fingers:
      joints: [l_gripper_l_finger_joint, l_gripper_r_finger_joint]
      signs: [1.0, -1.0]
      open: 0.020833
      closed: 0.0
      gap_closed: 0.0065
      kp: 200.0
      kd: 10.0
    neutral: [0.0, -0.55, 0.0, 0.75, 0.0, 1.26, 0.0]
    kp: 400.0
    kd: 40.0
    workspace:                     # the right arm's, mirrored in y
      work_table_x: 0.66
      work_table_height: 0.76
      work_table_size: [0.8, 1.8]
      placement:
        x: [0.45, 0.75]
        y: [0.10, 0.75]
        reach_center: [0.0, 0.3]
        reach_radius: 0.80
        yaw: [-3.141592653589793, 3.141592653589793]
        jig_x: [0.59, 0.60]
        jig_y: [0.18, 0.22]
        jig_yaw: [-0.05, 0.05]
        clearance: 0.03
        max_tries: 2000
