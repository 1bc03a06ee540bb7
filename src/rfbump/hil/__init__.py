"""The hardware-in-the-loop rig: real RSU and IVU agents, an emulated radio and vehicle.

``rfbump hil --scenario-file FILE`` starts a real RSU agent and a real IVU
agent as separate processes (``python -m rfbump rsu run`` / ``ivu run``) and
sits between them, on loopback only::

    RSU agent --UDP--> rig: channel at the vehicle --UDP (frame + RSSI)--> IVU agent
    (marker --UDP-->   rig: the marker's link  ----^)                       |
        ^                                                                    |
        |      RFB_VEHICLE_STATE (speed, odometer, heading)                 |
        +------- rig: vehicle <---- CAN (python-can udp_multicast) <--------+
                                    hop_limit = 0                 RFB_LIMIT_CMD
    (gpsd <--pty-- rig: NMEA of the vehicle's position;  IVU agent --TCP--> gpsd)

The scenario is the simulator's (:mod:`rfbump.sim.scenario`, read by
:func:`rfbump.scenarios.load`); the rig runs its first RSU serving the
forward carriageway and one vehicle (:mod:`rfbump.hil.site`). The IVU agent
runs the simulator's controller parameters and site table for that scenario
(:func:`rfbump.sim.engine.make_ivu_params`, checked before the run). Every
step (25 ms, a whole fraction of the scenario's ``dt_s``, in real time) the rig

* passes each frame the RSU agent sends through the simulator's channel
  models at the vehicle's position (:mod:`rfbump.hil.channel`), and the
  marker's frames (``positioning = "marker"``) through the marker's link;
  forwards what the vehicle would hear, with its RSSI, to the IVU agent;
* every 25 ms moves the vehicle by the simulator's longitudinal chain
  (:mod:`rfbump.hil.vehicle`) under the limit the limiter ECU's model took
  off the CAN bus (the last command held :data:`LIMITER_HOLD_S`), and
  publishes its speed, odometer (with the simulator's vehicle 0's scale
  error) and heading on the bus;
* with GNSS (``positioning = "gnss"`` or ``--gnss``), writes the vehicle's
  NMEA to a real gpsd that the IVU agent reads (:mod:`rfbump.hil.gnss`).

Faults (:class:`Faults`): bursts of dropped frames, a flood of forged frames,
a replay of everything recorded so far, kill -9 + restart of either agent.

It reports the simulator's metrics (same keys and definitions as ``rfbump
simulate --json``, :mod:`rfbump.hil.metrics`) plus a ``hil`` section with
what the rig saw; ``rfbump hil --compare`` runs the simulator on the same
scenario and prints the two side by side (:mod:`rfbump.hil.compare`).
"""

from __future__ import annotations

from .faults import Faults
from .rig import LIMITER_HOLD_S, Rig, run_hil, work_dir
from .site import HilSite, hil_site, write_site

__all__ = ["LIMITER_HOLD_S", "Faults", "HilSite", "Rig", "hil_site", "run_hil", "work_dir",
           "write_site"]  # fmt: skip
