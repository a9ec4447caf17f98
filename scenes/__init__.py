"""The bundled scenes (package data ``taichi_vehicle.scenes``): TOML files, one per scene;
``taichi-vehicle run --help`` lists them."""
