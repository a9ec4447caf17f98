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
    "Batch": "builder", "build_batch": "builder",
    "Control": "fields", "Model": "fields", "State": "fields",
    "Records": "record",
    "init": "runtime", "runtime_info": "runtime", "BackendError": "runtime",
    "Scene": "scene", "SceneError": "scene", "load_scene": "scene",
    "Simulator": "simulator",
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
