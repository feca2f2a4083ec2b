"""Robot models for the SIGMA fleet; each robot is a subpackage (`robots.mecanum`).

Robots never import the planner (`sigma.policy`, `sigma.train`).
"""
