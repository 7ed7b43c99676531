"""magman: control system and digital twin for a magnetic manipulator with a non-flat surface.

Everything inside is SI (m, s, kg, N, A, rad). See the README for the layer map.
"""

__version__ = "0.1.0"

from . import native_threads as _native_threads

_native_threads.limit()  # before anything imports numpy

from . import kernel_cache as _kernel_cache  # noqa: E402

_kernel_cache.configure()
