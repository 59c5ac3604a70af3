"""Positioning-action planning along a robot's path (paper section 5).

The geometric path (``path``: generalized Voronoi diagram of the room for a disc robot), the actions that
can be taken at each path node with their costs and fix covariances (``actions``, from any sensor model
that predicts a covariance), the action graph with its propagation rule (``graph``: odometry between
nodes, eq. 23 merging at an action, the 95 % area bound C_max checked at every path sample), the searches
(``search``: the paper's dynamic programme as printed, the exact Pareto search, FPAS, a conservative
Dijkstra), the paper's simple strategy (``simple``) and their benchmark (``bench``). Imports only
``uncertainty``; the scenario glue lives in the application (``vispos.studies.planning_problem``).
"""
