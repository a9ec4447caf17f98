"""The bundled grounds: expression and default parameters of each kind."""

BUNDLED = {
    "plane": ("z", {}),
    # angle in degrees; positive climbs towards +x, negative descends towards +x
    "slope": ("z - tan(angle*pi/180)*x", {"angle": 10.0}),
    "cosine": ("z - A*cos(k*x)", {"A": 0.5, "k": 1.0}),
    "cone": ("z - c*sqrt(x**2 + y**2)", {"c": 0.5}),
    "parabola": ("z - a*x**2", {"a": 0.05}),
    # the scene's terrain: ground.file or ground.terrain (see taichi_vehicle.terrain)
    "heightmap": ("z - heightmap(x, y)", {}),
}
