"""Compile the simulator's numba kernels ahead of the first run.

numba compiles a kernel on its first call (about 5 s for all of them on a 2-core machine) and
keeps the machine code in `backends/sim/__pycache__/kernels-<hash of the sources>` (or numba's
user cache when that is not writable), so later processes load it in a fraction of a second.
`python3 run.py` calls this once after installing, so that the first demo does not pay for
compiling; it also removes the caches of earlier source versions (backends/sim/__init__.py
says why there are versions). A test checks that it compiles exactly the argument types the
simulator passes.

Run: python -m backends.sim.warmup
"""

from __future__ import annotations

import math
import shutil
import time

import numpy as np

from . import kernel_cache_dir
from .config import ContactModel, Faults, HoleGeometry, SensorConfig
from .hole import HoleContact
from .joints import servo_step
from .plant import initial_state, plant_step
from .sensor import N_CONSTS, N_STATE


def compile_kernels() -> float:
    """Call every kernel once with the argument types the simulator uses; returns seconds."""
    t0 = time.perf_counter()
    q = np.zeros(6)
    servo_step(q, q.copy(), q - 1, q + 1, q + 0.01, 0.4, 0.001, np.empty(6), np.empty(6))
    contact = HoleContact(HoleGeometry(), ContactModel(), Faults())
    contact.step((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, -1.0), 0.0, 0.0)
    contact.floor(0.0, 0.0)
    K, Ks = np.zeros(N_CONSTS), np.zeros(N_STATE)
    K[0] = 1.0 / SensorConfig().rate_hz
    eye_f = np.asfortranarray(np.eye(3))  # Pinocchio hands rotations out Fortran-ordered
    eye4 = np.eye(4)
    plant_step(
        eye4,
        eye4,
        0.001,
        initial_state(),
        np.eye(3),
        contact.params,
        contact.vector,
        K,
        Ks,
        eye_f,
        np.zeros(3),
        eye_f,
        0.0,
        np.zeros((1, 6))[0],
        np.empty(6),
        True,  # held, and the gripper's holding torque: passed as the simulator passes them
        math.inf,
    )
    return time.perf_counter() - t0


def prune_stale_caches() -> int:
    """Delete the kernel caches of earlier source versions; returns how many."""
    current = kernel_cache_dir()
    stale = [d for d in current.parent.glob("kernels-*") if d.is_dir() and d != current]
    for d in stale:
        shutil.rmtree(d, ignore_errors=True)
    return len(stale)


def main() -> None:
    pruned = prune_stale_caches()
    print(
        f"simulator kernels ready in {compile_kernels():.1f} s"
        + (f" ({pruned} stale caches removed)" if pruned else ""),
        flush=True,
    )


if __name__ == "__main__":
    main()
