"""Model building (NumPy, batch first): a Scene and per-vehicle values -> the batch arrays of
every vehicle (points, groups, springs, masses, inertia, wheel roles, schedules), placed on
the ground; the coupled spoke solve's constant matrices."""
