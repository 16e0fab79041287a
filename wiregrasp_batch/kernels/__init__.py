"""Warp kernels of the batched lift (imported only by the simulation module)."""
