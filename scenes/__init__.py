"""Scene assets shipped with the package: real parts used by the benchmark (``parts/``)."""
