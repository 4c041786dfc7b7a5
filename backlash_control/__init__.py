"""Speed control of a two-inertia system with gear backlash (Odai & Hori, 2000).

The functional core (this package's modules other than the ``*_node`` adapters, and
``plant_node.model``) is plain numpy and never imports rclpy.
"""

__version__ = '0.1.0'
