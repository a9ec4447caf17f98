"""The NumPy reference: an independent, vectorised NumPy implementation of the step
(``numpy_step``, the paper's scheme and split_euler), of the implicit-friction scheme
(``numpy_schemes``) and of the reference over several processes (``chunked``). The tests'
oracle (the fused kernel equals it to round-off) and the benchmark's baseline."""

from .chunked import ChunkedReference, peak_rss_bytes, run_chunked
from .numpy_schemes import ImplicitFrictionReference
from .numpy_step import NumpyReference, ground_functions, slice_batch, tile_batch

__all__ = ["ChunkedReference", "ImplicitFrictionReference", "NumpyReference", "ground_functions",
           "peak_rss_bytes", "run_chunked", "slice_batch", "tile_batch"]
