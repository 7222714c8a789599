"""numba options shared by the compiled kernels of every room.

``LEAF`` is for a kernel that runs inside a per-drone loop and allocates nothing (a drone's physics substep,
its controller update, its IMU sample, one Kalman update): cached, and compiled without numba's runtime
(``_nrt=False``), so its array arguments are not reference-counted. With the runtime on, each compiled call
increments and decrements the count of every array argument it receives, each an atomic instruction; the fused
control loop (:mod:`swarm.env.fleet_loop`) passes about 45 arrays per call and spent about half its time on
those counts (``perf``: 52 % of its samples in ``NRT_incref``/``NRT_decref`` with 100 drones flying). A leaf
kernel that allocates an array does not compile (numba: "NRT required"), so the option cannot hide an
allocation; the kernels that allocate (the fleet-level entry points) keep the runtime.
"""

from __future__ import annotations

LEAF = {"cache": True, "_nrt": False}
