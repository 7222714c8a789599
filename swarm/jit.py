"""numba options shared by the compiled kernels of every room.

``LEAF`` is for a kernel that runs inside a per-drone loop and allocates nothing (a drone's physics substep,
its controller update, its IMU sample, one Kalman update): cached, and compiled without numba's runtime
(``_nrt=False``), so its array arguments are not reference-counted. With the runtime on, each compiled call
increments and decrements the count of every array argument it receives, each an atomic instruction; the fused
control loop (:mod:`swarm.env.fleet_loop`) passes about 45 arrays per call and spent about half its time on
those counts (``perf``: 52 % of its samples in ``NRT_incref``/``NRT_decref`` with 100 drones flying). A leaf
kernel that allocates an array does not compile (numba: "NRT required"), so the option cannot hide an
allocation; the kernels that allocate (the fleet-level entry points) keep the runtime.

:func:`fleet_threads` scopes how many of numba's threads a parallel kernel (``parallel=True``, a ``prange`` over
the drones: the fast path's control loop, :func:`swarm.env.fleet_loop.control_periods`) may use. Its drones
write only their own rows, so the result is the same for any count (``tests/test_fleet_loop.py``).
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

LEAF = {"cache": True, "_nrt": False}


def max_threads() -> int:
    """The most threads a parallel kernel can use here (numba's ``NUMBA_NUM_THREADS``: every core by default)."""
    import numba

    return int(numba.config.NUMBA_NUM_THREADS)


@contextmanager
def fleet_threads(threads: int) -> Iterator[None]:
    """Run the parallel kernels called inside on ``threads`` of numba's threads (0: :func:`max_threads`), and
    restore the caller's count after (numba's count is per calling thread)."""
    import numba

    want = max_threads() if threads == 0 else int(threads)
    prev = numba.get_num_threads()
    if want == prev:
        yield
        return
    numba.set_num_threads(want)
    try:
        yield
    finally:
        numba.set_num_threads(prev)
