"""The DDS environment of every process of the testbench: discovery kept to this host unless the
user asks for more, and the package's Fast DDS profile for it.

``ROS_AUTOMATIC_DISCOVERY_RANGE`` unset or ``LOCALHOST``, and no ``FASTRTPS_DEFAULT_PROFILES_FILE``
of the user's: :data:`PROFILE` applies — UDP on the loopback interface only, no shared memory, and
discovery announcements quick enough that processes started together match in about a second
rather than at the next three-second announcement — and the range becomes ``SYSTEM_DEFAULT``, so
that rmw_fastrtps leaves the profile as it is: its own ``LOCALHOST`` mode turns Fast DDS's builtin
transports back on (shared memory, and UDP sockets on every interface) whatever the profile or
``FASTDDS_BUILTIN_TRANSPORTS`` say. Any other range the user set (``SUBNET``), or a profile of the
user's, is kept, and Fast DDS then runs as they configure it (shared memory off unless they chose
``FASTDDS_BUILTIN_TRANSPORTS``).
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Mapping

#: The package's Fast DDS XML profile for discovery on this host.
PROFILE = Path(__file__).with_name('fastdds_localhost.xml')
RANGE_VAR = 'ROS_AUTOMATIC_DISCOVERY_RANGE'
PROFILE_VAR = 'FASTRTPS_DEFAULT_PROFILES_FILE'
LOCALHOST = 'LOCALHOST'
#: The range under which rmw leaves discovery and transports to the middleware's profile.
PROFILE_DECIDES = 'SYSTEM_DEFAULT'


def dds_environment(env: Mapping[str, str] | None = None) -> dict[str, str]:
    """``env`` (default: this process's) with the testbench's DDS settings filled in where the
    user set none (a second call changes nothing)."""
    env = dict(os.environ if env is None else env)
    # Shared memory off where Fast DDS honours it: a participant killed by SIGKILL can leave the
    # others blocked in publish until its lease expires (eProsima/Fast-DDS#5469), which would
    # freeze the bridge exactly when its watchdog must act.
    env.setdefault('FASTDDS_BUILTIN_TRANSPORTS', 'UDPv4')
    requested = env.get(RANGE_VAR) or LOCALHOST
    if requested == LOCALHOST and not env.get(PROFILE_VAR) and PROFILE.is_file():
        env[PROFILE_VAR] = str(PROFILE)
        env[RANGE_VAR] = PROFILE_DECIDES
    else:
        env[RANGE_VAR] = requested
    return env


def apply_dds_environment() -> None:
    """:func:`dds_environment` into this process's environment (before ``rclpy.init``: Fast DDS
    reads it when the first participant is created)."""
    os.environ.update(dds_environment())
