"""taichi-vehicle: many spring-and-rigid-body vehicles on implicit grounds, in Taichi.

Public API::

    import taichi_vehicle as tv
    tv.init(fp=64)                                  # ti.init on the CPU backend
    scene = tv.load_scene("cosine_wave", overrides={"ground.friction": 0.9})
    sim = tv.Simulator(scene, n_vehicles=64, per_vehicle={"ground.params.A": amplitudes})
    rec = sim.run()                                 # records of the whole scene
    rec.as_arrays()["body_com"]                     # (F, 64, 3)

The names are imported on first use (PEP 562), so ``import taichi_vehicle`` and the
command line's ``--help`` do not import Taichi.
"""

import importlib

_EXPORTS = {
    "Batch": "model.build", "build_batch": "model.build",
    "Control": "sim.fields", "Model": "sim.fields", "State": "sim.fields",
    "Records": "sim.record",
    "init": "sim.runtime", "runtime_info": "sim.runtime",
    "Scene": "config.scene", "load_scene": "config.scene",
    "Simulator": "sim.simulator",
    "SceneError": "errors", "BackendError": "errors", "MemoryLimitError": "errors",
    "GroundExpressionError": "errors", "TerrainError": "errors", "OutputError": "errors",
    "SweepError": "errors",
}

__all__ = sorted(_EXPORTS)
__version__ = "0.1.0"


def __getattr__(name):
    if name in _EXPORTS:
        value = getattr(importlib.import_module(f".{_EXPORTS[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'taichi_vehicle' has no attribute {name!r}")


def __dir__():
    return sorted(list(globals()) + __all__)
