# The shipped basis (ccb/data/furniture_basis.yaml) with a clearance controller in both
# connect actions, so that their action spaces are 3! and 4! orderings and the estimates
# choose where clearance goes (`ccb estimate insert --basis examples/clearance_basis.yaml
# --obstacles 2`). Walkouts only: the station does not feed signed distances yet.
# The schema is CausalControlBasis.from_yaml's (ccb/basis.py).
# Tolerances are first values, to be tuned against the connection check: pos [m],
# rot [rad], screw [rad]; pose converges when both its pos and rot parts are within them.
# Write floats with a dot (5.0e-3, not 5e-3): YAML 1.1 reads "5e-3" as text.

controllers:                       # Φ = {φ_6Dpose, φ_pos, φ_rot, φ_screw}  (Eq. 2)
  pose:
    kind: pose
    tolerance: 0.005               # [m] for position, and rot's 0.05 [rad] for orientation
    description: "φ_6Dpose = ½‖x − x_goal‖² over SE(3): put the object frame at a pose."
    params: {angle_tolerance: 0.05}  # [rad]
  pos:
    kind: pos
    tolerance: 0.005               # [m]
    description: "φ_pos = ½‖p − p_goal‖²: put the object frame at a position."
  rot:
    kind: rot
    tolerance: 0.05                # [rad]
    description: "φ_rot = 2 arccos(|q · q_goal|): align the object frame with a rotation."
  screw:
    kind: screw
    tolerance: 0.05                # [rad]
    description: "φ_screw = ½(q_wrist − q_goal_wrist)², q_goal_wrist = q_init_wrist + θ."
    params: {theta: 1.5708}        # θ [rad]: a quarter turn (the wrist roll spans 6.12 rad)
  clearance:                       # not the paper's: collision avoidance (ccb/clearance.py)
    kind: clearance
    tolerance: 0.04                # [m] influence − safe: met while every distance ≥ 0.01 m
    description: "φ_clearance = ½Σ(d₀ − d)₊²: keep the arm and the held part off obstacles."
    params: {influence: 0.05}      # [m] d₀, the distance below which a pair pushes back
  escape:                          # not the paper's: the connects' recovery (below)
    kind: ready
    tolerance: 0.01                # [rad] on the largest joint error
    description: "φ_ready = ½‖q − q_ready‖²: back off to the ready pose, out of a local minimum or a joint limit."
    params: {distance: 0.05}       # [m] the held site above its goal

causal_graphs:
  # Fig. 3: single-objective controllers, named phi-<controller> after the paper's φ. Once
  # a controller converges it induces an effect on the acted-on object obj (the held part,
  # or the gripper) for the given goal.
  phi-pose:  {controllers: [pose],  effects: ["at-pose(?obj, ?goal)"]}
  phi-pos:   {controllers: [pos],   effects: ["at-position(?obj, ?goal)"]}
  phi-rot:   {controllers: [rot],   effects: ["at-rotation(?obj, ?goal)"]}
  phi-screw: {controllers: [screw], effects: ["screwed(?obj, ?theta)"]}
  # Fig. 4: multi-objective connect actions, named like their temporal graphs: which
  # controllers, when they may run, and the composed effect. How to compose them is chosen
  # from the estimates over the action space (the permutations of the controllers). A
  # connect that stalls may escape: the escape controller runs alone, then the connect is
  # retried (the recovery chains "escape → c"; see `ccb evaluate`).
  insert:
    connect: true
    preconditions: ["holding(?obj)", "grounded(?target)", "can-insert(?obj, ?target)",
                    "at-pose(?obj, ready)"]
    controllers: [pos, rot, clearance]
    escape: escape
    effects: ["aligned(?obj, ?target)", "connected(?obj, ?target)"]
  screw:
    connect: true
    preconditions: ["holding(?obj)", "grounded(?target)", "can-screw(?obj, ?target)",
                    "at-pose(?obj, ready)"]
    controllers: [pos, rot, screw, clearance]
    escape: escape
    effects: ["aligned(?obj, ?target)", "screwed(?obj, ?theta)", "connected(?obj, ?target)"]

temporal_graphs:
  # Fig. 5. The compose step is the blue box: the selected composition of the causal graph.
  pick-up:
    params: [obj]
    steps: [gripper_open, {move: pre_grasp}, {move: grasp}, gripper_close, {move: post_grasp}]
  insert:
    params: [obj, target]
    steps: [{move: ready}, compose, connect, gripper_open]
  screw:
    params: [obj, target]
    steps: [{move: ready}, compose, connect, gripper_open]
