"""Hand-eye calibration of the camera to the arm's base (``assistd calibrate handeye``).

One job per module: ``marker`` (the marker and finding it), ``poses`` (where the arm goes),
``solve`` (checks, OpenCV's solver, residuals), ``routine`` (move, look, solve), ``verify``
(hover over detected objects), ``result`` (the written file), ``camera`` and ``sim`` (where
frames come from), ``command`` (the CLI's entry).
"""
