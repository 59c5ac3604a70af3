"""Overhead fish-eye camera positioning (paper sections 2.1 and 3.2): calibration, LED pipeline, model."""
