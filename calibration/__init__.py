"""Calibration: ChArUco boards, hand-eye (eye-in-hand / eye-to-hand) and five-point TCP.

Pure functions returning frozen dataclasses; ``T_a2b`` maps points in frame a into frame b, metres.

Modules
-------
boards        board definitions (``sinref_app/assets/boards/*.json``), legacy board-frame conversion
charuco       the only ``cv2.aruco`` user: board images, detection, drawing
board_pose    corner checks, PnP + LM refinement, reprojection errors
camera_model  intrinsics + distortion and their file readers
intrinsics    camera calibration from ChArUco views
handeye       all OpenCV hand-eye and robot-world methods, selection, residuals, motion checks
pose_plan     pose-sampling plans for the wizard
tcp           N-point TCP and tool axes from extra points
store         versioned calibration files (atomic, backups, validation)
board_export  printable PDF/PNG at true scale
pose_files    robot pose / pair file readers (JSON, ROS-I YAML, Tabb RWHEC)
synthetic     rendered boards and simulated hand-eye sessions
workflows     folder-level runs shared by the CLI and the app
errors        typed failures (CalibrationError / InputError subclasses)
"""
