"""Composition root: builds drivers from URLs and wires estimation, calibration and motion into jobs."""
