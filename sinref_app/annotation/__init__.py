"""The semi-automatic annotator, Qt-free: board pose -> proposed box -> key nudges -> reference.

Frames (metres, radians):

- ``board``: the OpenCV ChArUco frame (origin top-left chessboard corner, x right, y down, z INTO
  the table), ``T_board2cam`` from :mod:`sinref_app.calibration.board_pose`.
- ``up``: the board frame turned 180 degrees about its x axis (x along board x, y = -board y,
  z = board normal pointing UP out of the table; right-handed). Boxes are expressed in it.
- ``obj``: the annotation's object frame = ``up`` turned by the box's yaw about z, origin at the
  box centre. ``T_obj2cam = T_board2cam . T_up2board . T_obj2up``. It is the annotation's frame,
  not a CAD model's.

Modules: :mod:`.box` (box + frames), :mod:`.board` (board pose from a frame), :mod:`.proposal`
(box from depth), :mod:`.nudges` (key actions and the binding table), :mod:`.session` (state,
undo/redo, mask, record), :mod:`.store` (save, autosave, multi-view object records),
:mod:`.sim_operator` (the simulated operator), :mod:`.onboard` (the API every flow calls).
"""
