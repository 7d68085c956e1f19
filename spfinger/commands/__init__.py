"""The command modules of the ``spfinger`` CLI, in ``--help`` order."""

from spfinger.commands import demo, kinematics_cmds, sim_cmds

COMMAND_MODULES = (demo, kinematics_cmds, sim_cmds)
