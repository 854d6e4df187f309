"""Compiled per-cycle numerics (numba ``@njit``, cached on disk).

The 10 ms cycle's arithmetic lives here as array code that reads like the equations it implements;
the Python classes (``kinematics.TX90Kinematics``, ``controller.PriorVelocityController``,
``sim.compliant.CompliantContact``, ``sensor.ForceSensorModel``) validate their inputs, own the
state and call one kernel per stage. Nothing here imports a simulator or raises for user input:
kernels return status codes and the shells turn them into typed exceptions.

* :mod:`.chain` — forward kinematics and the tool Jacobian of a serial chain of revolute joints,
  and eq. (27)'s damped least-squares joint increment.
* :mod:`.control` — one cycle of the paper's controller, eqs. (3)–(28).
* :mod:`.contact` — the as-printed contact: the ball on the part's envelope behind the compliant
  sensor, with stick/slip friction, and the resulting wrench in the sensor frame.
* :mod:`.sensor` — the HEX-70 model's noise, bias drift, filter, tare, saturation and counts.

``cache=True`` writes the machine code next to the sources (``__pycache__``) the first time a
kernel is compiled (a few seconds); every later process loads it.
"""

from __future__ import annotations

import numba

#: the decorator of every kernel: no Python objects, compiled once and cached on disk
njit = numba.njit(cache=True, nogil=True, fastmath=False, error_model="numpy")

__all__ = ["njit"]
