"""SIGMA fleet: sheaf-informed decentralized MAPF on a grid, executed by mecanum robots.

Subpackages: `sigma.grid` (the discrete world). Planners, the policy, training, evaluation and
the fleet simulation build on it (see ARCHITECTURE in the project's design notes).
"""

__version__ = "0.1.0"
