# Franka Emika's Panda with its hand, from example-robot-data (Apache 2.0 licence). The
# schema is ccb.models.robot.RobotDescription; lengths [m], angles [rad].
name: panda
model: package://example-robot-data/robots/panda_description/urdf/panda.urdf
base_frame: panda_link0
# On a stand 0.20 m above the work table's top, 0.13 m behind its near edge, so that the hand
# reaches top-down all over the placement region from 0.09 m below the base (a column's grasp)
# to 0.45 m above it (a table leg carried over the standing legs). Level with the table top,
# it reached that carrying height (0.65 m above the base) only within 0.55 m of it.
base_pose: {xyz: [0.0, 0.0, 0.96], rpy: [0.0, 0.0, 0.0]}
gravity: false                     # off: stands in for the Panda's gravity compensation
freeze: {}
body_links: []
arms:
  - name: panda
    joints: [panda_joint1, panda_joint2, panda_joint3, panda_joint4, panda_joint5,
             panda_joint6, panda_joint7]
    gripper_frame: panda_hand_tcp    # between the fingertips: z out, y along the fingers
    fingers:
      joints: [panda_finger_joint1, panda_finger_joint2]
      signs: [1.0, 1.0]              # each finger's axis points away from the other
      open: 0.04
      closed: 0.0
      gap_closed: 0.0                # the rubber tips touch closed, 80 mm apart open
      kp: 200.0
      kd: 10.0
    neutral: [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]   # Franka's "ready" pose
    kp: 400.0
    kd: 40.0
    workspace:
      work_table_x: 0.53
      work_table_height: 0.76
      # x 0.13..0.93 m: the table's top (footprint radius 0.33 m) on its jig at x 0.47 m
      # needs the table from x 0.14 m.
      work_table_size: [0.8, 1.2]
      placement:
        # IK reaches every pose the supervisor moves through (grasp, pre-grasp, lift, carry
        # height, ready, retreat) from the neutral pose, top-down at the parts' yaws, in 30
        # seeded placements of each of swivel_chair and table.
        x: [0.30, 0.70]
        y: [-0.55, 0.55]
        reach_center: [0.0, 0.0]
        reach_radius: 0.72
        yaw: [-3.141592653589793, 3.141592653589793]
        jig_x: [0.47, 0.48]         # the far sockets of the table's top at r 0.70 m
        jig_y: [-0.02, 0.02]
        jig_yaw: [-0.05, 0.05]
        clearance: 0.03
        max_tries: 2000
