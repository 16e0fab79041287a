"""Planning: STL -> silhouette -> offset contour -> candidate points -> valid quadruples.

Pure geometry (NumPy, OpenCV, trimesh); only ``loading`` reads files. Never imports warp or
mujoco.
"""
