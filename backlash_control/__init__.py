"""Speed control of a two-inertia system with gear backlash (Odai & Hori, 2000).

Layers, each importing only those below it (import-linter contracts in setup.cfg check this):

- :mod:`.core` — plant model and simulation, observer, compensator, PID, design, metrics,
  identification: plain numpy/scipy, never rclpy;
- :mod:`.params` — the parameter specs, parameter files, configurations, the blocks built from
  them;
- :mod:`.ros` and the ``plant_node`` package — the ROS adapters (interfaces table, the nodes);
- :mod:`.tools` — launcher, recorder, replay, parameter client, plots, workflows;
- :mod:`.cli` — the ``backlash-testbench`` command line.

:mod:`.errors` and :mod:`.interrupts` are shared by every layer.
"""

__version__ = '0.1.0'
