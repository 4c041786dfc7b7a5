"""The DDS environment every process of the bench runs with: on this host by default (the
package's Fast DDS profile: UDP on loopback, no shared memory), the user's own choices kept."""
import os
import socket
import struct

from backlash_control.ros.dds import (
    PROFILE,
    PROFILE_DECIDES,
    PROFILE_VAR,
    RANGE_VAR,
    dds_environment,
)
from conftest import CONFIG, bin_path


def test_this_host_by_default_through_the_package_profile():
    for asked in ({}, {RANGE_VAR: 'LOCALHOST'}):
        env = dds_environment(asked)
        # rmw_fastrtps' own LOCALHOST mode would put shared memory and every interface back
        assert env[RANGE_VAR] == PROFILE_DECIDES and env[PROFILE_VAR] == str(PROFILE)
        assert env['FASTDDS_BUILTIN_TRANSPORTS'] == 'UDPv4'
        assert dds_environment(env) == env                       # a second call: the same
    text = PROFILE.read_text()
    assert '<address>127.0.0.1</address>' in text
    assert '<useBuiltinTransports>false</useBuiltinTransports>' in text


def test_the_users_range_and_profile_are_kept():
    env = dds_environment({RANGE_VAR: 'SUBNET'})
    assert env[RANGE_VAR] == 'SUBNET' and PROFILE_VAR not in env     # Fast DDS's own defaults
    env = dds_environment({PROFILE_VAR: '/etc/my_profile.xml'})
    assert env[RANGE_VAR] == 'LOCALHOST' and env[PROFILE_VAR] == '/etc/my_profile.xml'


def _udp_sockets(pid):
    """(address, port) of every UDP socket process ``pid`` holds (from /proc)."""
    inodes = set()
    for fd in os.listdir(f'/proc/{pid}/fd'):
        try:
            target = os.readlink(f'/proc/{pid}/fd/{fd}')
        except OSError:
            continue
        if target.startswith('socket:['):
            inodes.add(target[8:-1])
    out = []
    with open('/proc/net/udp') as f:
        for line in f.readlines()[1:]:
            fields = line.split()
            if fields[9] in inodes:
                addr, port = fields[1].split(':')
                out.append((socket.inet_ntoa(struct.pack('<I', int(addr, 16))), int(port, 16)))
    return out


def test_a_node_holds_no_socket_beyond_loopback_and_no_shared_memory(spawn):
    """Every UDP socket of a running node is bound to the loopback address (or is its receiver
    of multicast discovery, which the profile sends on loopback only), and it maps no Fast DDS
    shared-memory segment."""
    node = spawn.popen([bin_path('gear_torque_observer'), '--ros-args', '--params-file',
                        str(CONFIG)])
    res = spawn.run([bin_path('backlash-testbench'), 'param', 'get', 'gear_torque_observer',
                     'bandwidth'], timeout=60)                # up and answering over DDS
    assert res.returncode == 0, res.stderr
    sockets = _udp_sockets(node.pid)
    assert sockets and all(a.startswith('127.') or a.startswith('239.255.') for a, _ in sockets), \
        sockets
    with open(f'/proc/{node.pid}/maps') as f:
        assert not [line for line in f if '/dev/shm/fastrtps' in line]
    # the discovery group's receiver hears loopback only: the group is joined on lo alone
    groups = {a for a, _ in sockets if a.startswith('239.255.')}
    assert groups and all(_joined_on(g) == {'lo'} for g in groups), \
        {g: _joined_on(g) for g in groups}


def _joined_on(group: str) -> set[str]:
    """The interfaces this host has joined multicast ``group`` on (/proc/net/igmp)."""
    hexed = f'{struct.unpack("<I", socket.inet_aton(group))[0]:08X}'
    devices, device = set(), None
    with open('/proc/net/igmp') as f:
        for line in f.readlines()[1:]:
            if not line[0].isspace():
                device = line.split()[1]
            elif line.split()[0] == hexed:
                devices.add(device)
    return devices
