"""Geometry, the layer under every device and stage: the calibration files and their loading
(camera to base, workspace regions, intrinsics), and the arm's kinematics (the firmware's DH
model). It imports only ``types``, ``errors``, ``config`` and the package data."""
