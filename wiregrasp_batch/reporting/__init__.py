"""Reporting: one part's results written (``outcome``: validate, rank, write), its files,
pictures, exported grasps, the grasp to send and the printed text."""
