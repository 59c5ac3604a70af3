"""The studies: library functions that run the testbed and return results, for the commands and the report.

Accuracy evaluations (``overhead_eval``, ``landmark_eval`` with its ArUco comparison ``aruco``), the overhead and
on-board calibrations (``calibration``, ``calibrate_frames``, ``calibrate_onboard``), the validation campaigns
(``campaign``), the planning problem and its closed-loop execution (``planning_problem``, ``execute``), the
infrastructure design (``design``), golden frame sets (``golden``), the renderer's own errors (``render_fidelity``,
``renderer_study``), agents in network namespaces (``netns_run``) and the benchmarks (``bench``). None of them
draws a figure or parses a command line of another: that is the report's and the command modules' work.
"""
