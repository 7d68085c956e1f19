"""The command modules of the ``spfinger`` CLI, in ``--help`` order."""

from spfinger.commands import kinematics_cmds

COMMAND_MODULES = (kinematics_cmds,)
