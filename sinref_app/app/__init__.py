"""The Qt-free composition layer: the flows that the window, the command line and the tests call.

- :mod:`~sinref_app.app.cell`: the devices by URL behind the safety layer (``CellSession``);
- :mod:`~sinref_app.app.teach`: onboard an object through the annotator's model;
- :mod:`~sinref_app.app.find`: find every onboarded object (perception + poses + the transform chain);
- :mod:`~sinref_app.app.grasp_all`: plan and run "grasp all";
- :mod:`~sinref_app.app.demo`: the headless job built from them (``sinref demo``);
- :mod:`~sinref_app.app.calibration_flow`, :mod:`~sinref_app.app.settings`, :mod:`~sinref_app.app.project`,
  :mod:`~sinref_app.app.estimators` (the estimator registry).

No PySide6 and no pybullet here (scene set-up on the simulated cell lives in ``drivers/sim``).
"""
