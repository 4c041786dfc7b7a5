"""The DDS environment of every process of the testbench: discovery kept to this host unless the
user asks for more, and the package's Fast DDS profile for it.

``ROS_AUTOMATIC_DISCOVERY_RANGE`` defaults to ``LOCALHOST`` (a bench run must not talk to the rest
of a LAN); ``SUBNET`` (or any other range) set by the user is kept, and then Fast DDS runs with
its own defaults. With ``LOCALHOST`` and no ``FASTRTPS_DEFAULT_PROFILES_FILE`` of the user's,
:data:`PROFILE` applies: UDP on the loopback interface only, and discovery announcements quick
enough that processes started together match in about a second rather than at the next
three-second announcement.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Mapping

#: The package's Fast DDS XML profile for discovery on this host.
PROFILE = Path(__file__).with_name('fastdds_localhost.xml')
RANGE_VAR = 'ROS_AUTOMATIC_DISCOVERY_RANGE'
PROFILE_VAR = 'FASTRTPS_DEFAULT_PROFILES_FILE'


def dds_environment(env: Mapping[str, str] | None = None) -> dict[str, str]:
    """``env`` (default: this process's) with the testbench's DDS settings filled in where the
    user set none."""
    env = dict(os.environ if env is None else env)
    env.setdefault(RANGE_VAR, 'LOCALHOST')
    # Shared memory off also where the user's range or profile leaves the transports to Fast
    # DDS: a participant killed by SIGKILL can leave the others blocked in publish until its
    # lease expires, which would freeze the bridge exactly when its watchdog must act.
    env.setdefault('FASTDDS_BUILTIN_TRANSPORTS', 'UDPv4')
    if env[RANGE_VAR] == 'LOCALHOST' and not env.get(PROFILE_VAR) and PROFILE.is_file():
        env[PROFILE_VAR] = str(PROFILE)
    return env


def apply_dds_environment() -> None:
    """:func:`dds_environment` into this process's environment (before ``rclpy.init``: Fast DDS
    reads it when the first participant is created)."""
    os.environ.update(dds_environment())
