"""The SLAM front end: planar geometry, scan matching, the laser's likelihood field, the localizer's tracker and loop closure on a pose graph.

May import numpy, scipy, gtsam, numba and each other; never the model, the memory or anything above.
"""
