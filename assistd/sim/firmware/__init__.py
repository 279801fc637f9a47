"""An emulator of the myCobot 280 firmware that speaks the real serial protocol on a pty.

It stands in for the arm in every test of the executor: the real ``pymycobot.MyCobot280`` opens
:attr:`MyCobot280Emulator.port` (a pseudo-terminal slave) exactly as it opens ``/dev/ttyTHS1``
on the JetCobot, so the code under test cannot tell the difference short of timing. The arm it
emulates moves by the vendor's URDF, not the controller's kinematics, so a mistake in those
shows. The protocol, the model and the faults are specified in docs/firmware-emulator.md.

Modules: :mod:`.protocol` (frames and values on the wire), :mod:`.urdf` (the arm's FK and IK),
:mod:`.motion` (moves, straight lines, gripper), :mod:`.state` (the command handlers),
:mod:`.server` (the pty and its thread); :mod:`.config` and :mod:`.hooks` hold the types.
"""

from assistd.arms.base import Pose
from assistd.sim.firmware.config import EmulatorConfig, FirmwareFaults, Silence
from assistd.sim.firmware.hooks import ArmSnapshot, ArmWorldHooks, NullWorldHooks
from assistd.sim.firmware.protocol import Cmd, FrameParser, encode_frame
from assistd.sim.firmware.server import MyCobot280Emulator, ReceivedFrame
from assistd.sim.firmware.urdf import (
    _ik_table,  # noqa: F401  (tests time the IK without building its table)
    _urdf_chain,  # noqa: F401  (tests clear its cache)
    urdf_flange,
    urdf_inverse_kinematics,
)

__all__ = [
    "ArmSnapshot",
    "ArmWorldHooks",
    "Cmd",
    "EmulatorConfig",
    "FirmwareFaults",
    "FrameParser",
    "MyCobot280Emulator",
    "NullWorldHooks",
    "Pose",
    "ReceivedFrame",
    "Silence",
    "encode_frame",
    "urdf_flange",
    "urdf_inverse_kinematics",
]
