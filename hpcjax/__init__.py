"""hpcjax: a JAX engine for human-prosthesis collaboration (HPC) on a planar FS-IC walker.

Double precision is switched on at import: the walker's contact is stiff and the fidelity
bounds (0.5 deg, 5 ms) are met in float64; float32 drifts over 2,200 implicit steps.
"""
import os as _os

import jax as _jax

_jax.config.update("jax_enable_x64", True)
if not _os.environ.get("HPCJAX_NO_CACHE"):
    _cache = _os.environ.get("HPCJAX_CACHE_DIR", _os.path.join(_os.path.expanduser("~"), ".cache", "hpcjax", "jax"))
    _jax.config.update("jax_compilation_cache_dir", _cache)
    _jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)

__version__ = "0.1.0"
