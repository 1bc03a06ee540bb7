"""The runtime daemons' shared plumbing (JSON-lines logs, config files, clocks).

The RSU agent lives in :mod:`rfbump.agents.rsu_agent`, the IVU agent in
:mod:`rfbump.agents.ivu_agent`; the hardware-in-the-loop rig in
:mod:`rfbump.hil`.
"""
