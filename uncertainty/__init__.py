"""Pure-NumPy uncertainty mathematics for vision-based mobile-robot positioning.

This package is the base layer of vispos (Skrzypczyński, "Uncertainty models of vision sensors in mobile
robot positioning"): SE(2) poses ``[x, y, theta]`` with their analytic Jacobians (``se2``), Gaussian pose
estimates with first-order compounding and static Kalman merging after Smith & Cheeseman 1987
(``gaussian``), and the equiprobability ellipses whose 95 % area is the paper's scalar measure of
positional uncertainty (``ellipse``, eq. 15-17); the sensor models, the odometry model and the
uncertainty maps build on these. Units are SI throughout (m, rad, m²), angles are wrapped to (-pi, pi],
and the covariance order is ``[x, y, theta]``. Nothing here imports OpenCV or PyBullet.
"""
