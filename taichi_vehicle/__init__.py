"""taichi-vehicle: many spring-and-rigid-body vehicles on implicit grounds, in Taichi.

Public API::

    import taichi_vehicle as tv
    tv.init(fp=64)                                  # ti.init on the CPU backend
    scene = tv.load_scene("cosine_wave", overrides={"ground.friction": 0.9})
    sim = tv.Simulator(scene, n_vehicles=64, per_vehicle={"ground.params.A": amplitudes})
    rec = sim.run()                                 # records of the whole scene
    rec.as_arrays()["body_com"]                     # (F, 64, 3)
"""

from .builder import Batch, build_batch
from .fields import Control, Model, State
from .record import Records
from .runtime import init
from .scene import Scene, SceneError, load_scene
from .simulator import Simulator

__all__ = ["Batch", "Control", "Model", "Records", "Scene", "SceneError", "Simulator", "State",
           "build_batch", "init", "load_scene"]
__version__ = "0.1.0"
