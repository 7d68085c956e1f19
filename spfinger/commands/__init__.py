"""The command modules of the ``spfinger`` CLI, in ``--help`` order."""

from spfinger.commands import (
    calib_cmds,
    data_cmds,
    demo,
    device_cmds,
    drive_cmds,
    hand_cmds,
    kinematics_cmds,
    lab_cmds,
    run_cmds,
    sim_cmds,
)

COMMAND_MODULES = (demo, data_cmds, kinematics_cmds, sim_cmds, device_cmds, calib_cmds,
                   drive_cmds, hand_cmds, run_cmds, lab_cmds)
