"""One thread for the native math libraries (OpenBLAS, OpenMP, MKL) unless the user asks for more.

magman's arrays are small (a 16-coil allocation, a 5-state ball, a 3 x 3 camera model), far below
the sizes where a threaded BLAS routine is faster than a single thread. OpenBLAS, numpy's default,
still starts a thread per core and lets those threads spin while they wait for work: a simulated
episode then keeps a second core busy for nothing (its process CPU time is twice its wall time),
which takes that core from what runs beside it: the other study workers, the dashboard's server
process, the camera capture. So the package sets the libraries' thread counts to 1 before numpy is
first imported, through the environment variables the libraries read when they load; child
processes (study workers, the frame process) inherit them. A variable the user has set is left as
it is, and where numpy was imported before magman the libraries have already chosen.
"""

from __future__ import annotations

import os

#: The variables read by OpenBLAS, OpenMP runtimes (also OpenBLAS's OpenMP build) and MKL.
THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def limit() -> None:
    """Set each of :data:`THREAD_VARIABLES` to 1 where the environment does not set it."""
    for name in THREAD_VARIABLES:
        os.environ.setdefault(name, "1")
