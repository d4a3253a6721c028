"""A KRC command's flag bits, strategies and float-block offsets as plain ints, for compiled code.

numba freezes a module's global ints into a kernel when it compiles it, but not enum members, so
the emulated KRC's command check (:mod:`.command_check`) and its set points (:mod:`.setpoints`)
read these instead of :class:`~anycontact.hal.interface.CmdFlags` / ``Strategy``. The offsets
index a :class:`~anycontact.hal.interface.Command`'s float block in wire order (``Command.floats``).
"""

from __future__ import annotations

from anycontact.hal.interface import CMD_FLOAT_FIELDS, CmdFlags, Strategy, float_offsets

JNTPOS, JNTTRQ = int(CmdFlags.JNTPOS), int(CmdFlags.JNTTRQ)
JNTSTIFF, JNTDAMP = int(CmdFlags.JNTSTIFF), int(CmdFlags.JNTDAMP)
CARTPOS, TCPFT = int(CmdFlags.CARTPOS), int(CmdFlags.TCPFT)
CARTSTIFF, CARTDAMP = int(CmdFlags.CARTSTIFF), int(CmdFlags.CARTDAMP)
JOINT_POSITION, CARTESIAN_IMPEDANCE = int(Strategy.JOINT_POSITION), int(Strategy.CARTESIAN_IMPEDANCE)
#: field name -> start of that field in a Command's wire-order float block
CMD_OFF = float_offsets(CMD_FLOAT_FIELDS)
#: where the joint fields start in the float block
CMD_POS, CMD_TRQ = CMD_OFF["jnt_pos"], CMD_OFF["add_jnt_trq"]
CMD_STIFF, CMD_DAMP = CMD_OFF["jnt_stiffness"], CMD_OFF["jnt_damping"]
