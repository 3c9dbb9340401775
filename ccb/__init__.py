"""ccb: the causal control basis of composable object-centric controllers, on Drake."""

__version__ = "0.1.0"
