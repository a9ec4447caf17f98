"""Configuration: the scene schema (every key, its kind, range and default), scene files ->
:class:`~taichi_vehicle.config.scene.Scene` with dotted overrides, and the integration
schemes as data."""
