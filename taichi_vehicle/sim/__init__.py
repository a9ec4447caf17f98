"""Simulation: lane maths and packing, the Taichi fields (Model, State, Control), the passes,
the fused step kernel, records, limits, the Taichi runtime and the host-side Simulator."""
