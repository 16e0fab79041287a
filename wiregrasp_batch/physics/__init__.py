"""Physics: convex decomposition and its cache, the MjSpec scene, the per-world state and the
verdict rules, the batched mujoco_warp lift and its kernels, the MuJoCo C backend and the choice
between them, the trials and the ranking.

Modules import the project's modules at their top. mujoco, warp and mujoco_warp are imported in
the functions that use them, and so are ``warp_batch`` and ``lift_kernels`` (which import warp
and mujoco_warp at their top): planning, ``--help`` and the MuJoCo C backend load none of warp.
"""
