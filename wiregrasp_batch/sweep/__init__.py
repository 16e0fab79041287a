"""Sweeps over many STL files: the driver, its inputs, jobs, workers and rows, the SQLite store
and the HTML report made from it."""
