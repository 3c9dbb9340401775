# A stool with its three legs screwed in and its post still on the table:
# `ccb plan stool --goal-scene examples/stool_legs_only.yaml` plans the legs only.
# Part poses X_WP: xyz [m], rpy [rad] (Drake's RollPitchYaw).
furniture: stool
parts:
  seat: {xyz: [0.6, -0.2, 0.76], rpy: [0.0, 0.0, 0.0]}
  leg0: {xyz: [0.6, -0.07, 0.766], rpy: [0.0, 0.0, 0.0]}
  leg1: {xyz: [0.4874, -0.265, 0.766], rpy: [0.0, 0.0, 0.0]}
  leg2: {xyz: [0.7126, -0.265, 0.766], rpy: [0.0, 0.0, 0.0]}
  post: {xyz: [0.55, -0.6, 0.76], rpy: [0.0, 0.0, 0.0]}
