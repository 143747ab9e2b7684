"""SinRef Studio: single-reference 6-DoF object pose estimation and the robot cell around it.

Layering (pure math -> IO -> drivers -> app -> Qt):
``sinref_app.geometry`` (NumPy only) -> ``sinref_app.io`` (files) -> ``sinref_app.estimation`` /
``sinref_app.calibration`` / ``sinref_app.model`` (torch) / ``sinref_app.drivers`` (device IO) ->
``sinref_app.cli`` -> ``sinref_app.ui`` (the only importer of PySide6).

Frame convention everywhere: ``T_a2b`` is a 4x4 homogeneous transform that maps points expressed
in frame ``a`` into frame ``b`` (``p_b = T_a2b @ p_a``), as in OpenCV, BOP and pytransform3d.
Units: metres and radians unless a name says otherwise (``_mm``, ``_deg``).
"""

__version__ = "0.1.0"
