"""Experiment grids (``phased-amp experiment``): the grid file, one run as a Ray task, the runner, the
shared judge, and the report's tables and figures."""
