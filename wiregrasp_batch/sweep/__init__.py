"""Sweeps over many STL files: the driver, its workers and the SQLite store."""
