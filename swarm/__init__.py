"""swarm: a multi-agent simulator of a quadrotor delivery swarm on Drake, PettingZoo, GTSAM and OpenCV.

Rooms (one concept per module):

* :mod:`swarm.world`     - airframe from its bill of materials, SDF, battery, Drake plant, scenarios.
* :mod:`swarm.agents`    - what runs on a drone: cascaded PID control, vision, SLAM, policies.
* :mod:`swarm.planning`  - the pickup-and-delivery MILP and its heuristic.
* :mod:`swarm.delivery_v0` - the PettingZoo environment.

Nothing heavy is imported here: importing :mod:`swarm` does no work.
"""

from __future__ import annotations

__version__ = "0.1.0"
