"""Arm drivers, a device layer: the protocol the controller drives (``base``), the myCobot
280 over its serial port (``mycobot``), the dry run (``dry_run``), the real driver on the
firmware emulator (``sim``), and the one a config names (``factory``)."""
