"""The Qt-free composition layer: the flows that the window, the command line and the tests call.

- :mod:`~sinref_app.app.cell`: the devices by URL behind the safety layer (``CellSession``);
- :mod:`~sinref_app.app.teach`: onboard an object through the annotator's model;
- :mod:`~sinref_app.app.find`: find every onboarded object (perception + poses + the transform chain);
- :mod:`~sinref_app.app.grasp_all`: plan and run "grasp all";
- :mod:`~sinref_app.app.calibration_flow`, :mod:`~sinref_app.app.settings`, :mod:`~sinref_app.app.project`,
  :mod:`~sinref_app.app.estimators` (the estimator registry).

No PySide6, no pybullet and no simulator branch here: a ``sim://`` cell is opened through the same
drivers as a real one (its process serves HSES, Modbus TCP and an RGB-D stream); what only a
harness does on the simulated cell (staging, trial scenes, the simulated operator, the headless
demo) lives in :mod:`sinref_app.bench` and is passed in by the caller.
"""
