"""The PyBullet testbed: scenarios, the rendered world and its cameras.

``scenario`` reads and validates a room (walls, obstacles, cameras, lenses, robots, landmarks, sensor
effects, tolerances) and draws installations from its tolerances; ``world``, ``meshes``, ``landmarks`` and
``patterns`` build it in PyBullet (``bullet``: the connection); ``render``, ``gl``, ``regions`` and
``fisheye`` render pinhole frames with TinyRenderer and fish-eye frames from cube maps, with regions of
interest; ``sensor`` turns clean renders into 8-bit frames (illumination, vignetting, blur, noise);
``testbed`` puts it together (LED pairs, on-board views, ground truth from ``groundtruth``); ``frames``,
``occlusion``, ``placement`` (where a robot can stand), ``systematics`` and ``fix_models`` (the sensors'
two-level fix models as the planner and the agents use them) serve the studies above.
"""
