"""SIGMA fleet: sheaf-informed decentralized MAPF on a grid, executed by mecanum robots.

Packages, each using only those before it: `sigma.grid` (the discrete world), `sigma.planners`
(PIBT, LaCAM, the collision shield), `sigma.policy` (the network and its checkpoints),
`sigma.train`, `sigma.eval`, and `sigma.fleet` (plans executed by robots; `python -m
sigma.fleet_sim`). Each has a README.md beside its code.
"""

__version__ = "0.1.0"
