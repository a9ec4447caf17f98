"""Applications: the command line (``app``: run, sweep, render, bench), its shared
argument handling and output writing."""
