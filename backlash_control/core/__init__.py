"""The functional core: plant model and simulation, observer, compensator, PID, design, metrics,
identification — plain numpy/scipy, never rclpy (an import-linter contract checks it).

Modules take SI values and :class:`~backlash_control.core.model.PlantModel` s; none of them reads a
parameter file or knows a topic.
"""
