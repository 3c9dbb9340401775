"""Drake LeafSystems: controllers, nullspace composition, the supervisor, kinematics."""
