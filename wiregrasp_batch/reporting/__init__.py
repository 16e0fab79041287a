"""Reporting: result files, pictures, exported grasps and the HTML report of a sweep."""
