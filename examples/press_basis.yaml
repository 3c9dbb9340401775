controllers:
  pose:
    kind: pose
    tolerance: 0.005
    description: 'φ_6Dpose = ½‖x − x_goal‖² over SE(3): put the object frame at a
      pose.'
    params:
      angle_tolerance: 0.05
  pos:
    kind: pos
    tolerance: 0.005
    description: 'φ_pos = ½‖p − p_goal‖²: put the object frame at a position.'
    params: {}
  rot:
    kind: rot
    tolerance: 0.05
    description: 'φ_rot = 2 arccos(|q · q_goal|): align the object frame with a rotation.'
    params: {}
  screw:
    kind: screw
    tolerance: 0.05
    description: φ_screw = ½(q_wrist − q_goal_wrist)², q_goal_wrist = q_init_wrist
      + θ.
    params:
      theta: 1.5708
causal_graphs:
  phi-pose:
    connect: false
    preconditions: []
    controllers:
    - pose
    effects:
    - at-pose(?obj, ?goal)
  phi-pos:
    connect: false
    preconditions: []
    controllers:
    - pos
    effects:
    - at-position(?obj, ?goal)
  phi-rot:
    connect: false
    preconditions: []
    controllers:
    - rot
    effects:
    - at-rotation(?obj, ?goal)
  phi-screw:
    connect: false
    preconditions: []
    controllers:
    - screw
    effects:
    - screwed(?obj, ?theta)
  insert:
    connect: true
    preconditions:
    - holding(?obj)
    - grounded(?target)
    - can-insert(?obj, ?target)
    - at-pose(?obj, ready)
    controllers:
    - pos
    - rot
    effects:
    - aligned(?obj, ?target)
    - connected(?obj, ?target)
  screw:
    connect: true
    preconditions:
    - holding(?obj)
    - grounded(?target)
    - can-screw(?obj, ?target)
    - at-pose(?obj, ready)
    controllers:
    - pos
    - rot
    - screw
    effects:
    - aligned(?obj, ?target)
    - screwed(?obj, ?theta)
    - connected(?obj, ?target)
  press:
    connect: true
    preconditions:
    - holding(?obj)
    - grounded(?target)
    - can-press(?obj, ?target)
    - at-pose(?obj, ready)
    controllers:
    - pos
    - rot
    effects:
    - connected(?obj, ?target)
temporal_graphs:
  pick-up:
    params:
    - obj
    steps:
    - gripper_open
    - move: pre_grasp
    - move: grasp
    - gripper_close
    - move: post_grasp
  insert:
    params:
    - obj
    - target
    steps:
    - move: ready
    - compose
    - connect
    - gripper_open
  screw:
    params:
    - obj
    - target
    steps:
    - move: ready
    - compose
    - connect
    - gripper_open
  press:
    params:
    - obj
    - target
    steps:
    - move: ready
    - compose
    - connect
    - gripper_open
