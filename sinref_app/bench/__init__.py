"""Benchmark harnesses (above the flows and the window, below the command line).

- :mod:`~sinref_app.bench.predict`: an estimator over a BOP set with the single-reference protocol
  (:mod:`sinref_app.io.bop_protocol`), mask sources gt / auto / cnos;
- :mod:`~sinref_app.bench.predict_second_view`: what a second reference view per object changes;
- :mod:`~sinref_app.bench.perception`: proposals, identification and poses without ground truth;
- :mod:`~sinref_app.bench.annotate`: the annotator's proposal, presses and timings on the sim cell.
"""
