"""magman keeps the native math libraries at one thread per process unless the user asks for more."""

from __future__ import annotations

import os
import subprocess
import sys

PROBE = """
import os
import magman
import numpy as np
a = np.random.default_rng(0).standard_normal((400, 400))
for _ in range(5):
    a = a @ a.T / 400.0  # large enough that a threaded OpenBLAS starts its threads
print(os.environ["OPENBLAS_NUM_THREADS"], len(os.listdir("/proc/self/task")))
"""


def _probe(**env: str) -> tuple[str, int]:
    environment = {k: v for k, v in os.environ.items() if not k.endswith("_NUM_THREADS")}
    environment.update(env)
    out = subprocess.run([sys.executable, "-c", PROBE], env=environment, capture_output=True, text=True,
                         check=True).stdout.split()
    return out[0], int(out[1])


def test_one_native_thread_by_default():
    assert _probe() == ("1", 1)


def test_the_users_thread_count_is_kept():
    setting, threads = _probe(OPENBLAS_NUM_THREADS="2")
    assert setting == "2" and threads == min(2, os.cpu_count())
