"""Physics: convex decomposition and its cache, the MjSpec scene, verdict rules, the batched
mujoco_warp lift, the MuJoCo C backend and the choice between them.
"""
