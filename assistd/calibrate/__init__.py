"""Calibration to one robot: the camera to the arm's base and the symbol reader to its blocks.

``handeye``       ``assistd calibrate handeye``: the ArUco marker on the gripper, OpenCV's
                  hand-eye solver, the camera-to-base file (one module per step)
``symbol_faces``  ``assistd calibrate symbols``: the user's own printed faces for the reader
``symbol_survey`` its frame: the blocks numbered, the table and the marked image
``symbol_labels`` its labels: each block's reading accepted, corrected or skipped

Both write into ``calibration.dir``, which :mod:`assistd.geometry.calibration` reads.
"""
