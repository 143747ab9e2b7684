"""Qt (PySide6) layer of SinRef Studio: the only package that imports PySide6.

Views take Qt-free models from the other packages and run long jobs on worker threads.
"""
