"""The paper's image pipelines, on images alone (no PyBullet): they run on rendered and on real frames.

``overhead``: the LED pipeline of the ceiling fish-eye cameras (difference images, clusters, centres, the
spherical transformation, the LED pattern, pose and covariance) and their calibration; ``landmark``: the
A4 coded landmarks (layout, code, generator, detection: colour segmentation, edge lines, sub-pixel corners,
code reading, pose); ``lens`` and ``pinhole``: the camera models; ``atomic`` and ``jsonable``: how results
are written. Imports only ``uncertainty`` of the project.
"""
