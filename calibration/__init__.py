"""Calibration: ChArUco boards, hand-eye (eye-in-hand / eye-to-hand) and five-point TCP."""
