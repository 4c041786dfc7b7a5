"""The DDS environment every process of the bench runs with: discovery on this host by default,
the package's Fast DDS profile there, and the user's own choices kept."""
import os
import socket
import struct

from backlash_control.ros.dds import PROFILE, PROFILE_VAR, RANGE_VAR, dds_environment

from conftest import CONFIG, bin_path

#: Fast DDS's well-known ports of domain d: 7400 + 250 d, and the 250 above (RTPS port mapping).
PORT_BASE, DOMAIN_GAIN = 7400, 250


def test_localhost_by_default_with_the_package_profile():
    env = dds_environment({})
    assert env[RANGE_VAR] == 'LOCALHOST' and env[PROFILE_VAR] == str(PROFILE)
    assert env['FASTDDS_BUILTIN_TRANSPORTS'] == 'UDPv4'
    assert PROFILE.is_file() and b'127.0.0.1' in PROFILE.read_bytes()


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


def test_a_node_listens_for_dds_on_loopback_only(spawn):
    """Every socket a node holds on its domain's DDS ports (discovery and data) is bound to
    127.0.0.1, not to every interface."""
    node = spawn.popen([bin_path('gear_torque_observer'), '--ros-args', '--params-file',
                        str(CONFIG)])
    res = spawn.run([bin_path('backlash-testbench'), 'param', 'get', 'gear_torque_observer',
                     'bandwidth'], timeout=60)                # up and answering over DDS
    assert res.returncode == 0, res.stderr
    domain = int(spawn.env['ROS_DOMAIN_ID'])
    low = PORT_BASE + DOMAIN_GAIN * domain
    dds = [(a, p) for a, p in _udp_sockets(node.pid) if low <= p < low + DOMAIN_GAIN]
    assert dds and all(a == '127.0.0.1' for a, _ in dds), dds
