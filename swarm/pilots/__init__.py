"""Ground stations: what flies the drones from outside (the scripted swarm, a random baseline).

A ground station sees only what the env publishes (observations and :class:`swarm.env.broadcast.FleetBroadcast`)
and answers with actions (``actions(observations, broadcast)``) and loading orders (``loading_orders``).
"""

from swarm.pilots.random_policy import RandomPolicy
from swarm.pilots.scripted import ScriptedSwarm

__all__ = ["RandomPolicy", "ScriptedSwarm"]
