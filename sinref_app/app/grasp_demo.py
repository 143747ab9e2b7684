"""Former home of the headless demo; kept as a thin shim. The job is :mod:`sinref_app.app.demo`,
split into the flows :mod:`~sinref_app.app.cell`, :mod:`~sinref_app.app.teach`,
:mod:`~sinref_app.app.find` and :mod:`~sinref_app.app.grasp_all`."""

from sinref_app.app.demo import DemoReport, run_demo

run_grasp_demo = run_demo

__all__ = ["DemoReport", "run_demo", "run_grasp_demo"]
