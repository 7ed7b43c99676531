"""magman: control system and digital twin for a magnetic manipulator with a non-flat surface.

Everything inside is SI (m, s, kg, N, A, rad). See the README for the layer map.
"""

__version__ = "0.1.0"

from . import kernel_cache as _kernel_cache

_kernel_cache.configure()
