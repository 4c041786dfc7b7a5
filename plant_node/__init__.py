"""The plant / hardware bridge node and its backends.

- :mod:`.node` — the ROS adapter (``plant_node`` executable, node ``plant``);
- :mod:`.backends` — the hardware interface (``read``/``write``) and the simulated bench;
- :mod:`.cia402` — a CANopen CiA 402 drive; :mod:`.drive_dictionary` its object dictionary;
  :mod:`.emulated_drive` the simulated bench behind that dictionary; :mod:`.udp_can` the
  two-process CAN bus the emulated drive can run on;
- :mod:`.safety` and :mod:`.realtime` — the safety supervisor and the wall-clock loop's timing,
  plain Python.

The plant model itself is core (:mod:`backlash_control.core.plant`): ``simulate``, the design and
identification use it too.
"""
