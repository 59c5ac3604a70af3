"""The application: the ``vispos`` command line, the studies it runs and the report.

``cli`` assembles the commands (``*_cmd`` modules: render, detect, calibrate, validate, plan, negotiate,
bench, reproduce, scenario, landmarks); the studies are library functions those commands call (the
validation campaigns in ``campaign``, the accuracy evaluations ``overhead_eval`` and ``landmark_eval``, the
calibration frames, the planning problem and its closed-loop execution); ``figures`` and ``report`` draw
and write the report of ``vispos reproduce``.
"""
