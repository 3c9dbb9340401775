"""Drake LeafSystems: controllers, nullspace composition, supervisor, connection monitor."""
