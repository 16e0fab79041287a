"""wiregrasp_batch: find and prove grasps for four-wire grippers.

Planning (silhouette -> offset contour -> candidate points -> quadruples) is pure NumPy/OpenCV;
validation steps every quadruple at once in one batched mujoco_warp world.
"""

__version__ = "0.1.0"
