"""Grasping: the transform chain with its confidence gate (``chain``) and the grasp planners (``planners``)."""
