"""A python-can bus between two processes of this host, over UDP on the loopback interface.

The emulated drive can run in a process of its own (``can.interface: backlash_udp``), as a real
drive is a device of its own: its simulation and its CANopen stack then take no time from the
bridge's loop. python-can's own inter-process buses need a kernel module (``vcan``) or multicast on
the loopback interface, neither of which a test machine can be assumed to have; this is the
point-to-point equivalent, registered as a python-can interface plugin (``can.interface`` entry
point), so canopen and python-can use it like any other bus.

``channel`` is ``'LOCAL_PORT'`` or ``'LOCAL_PORT:PEER_PORT'`` (UDP ports on 127.0.0.1; 0 binds a
free port, see :attr:`UdpLoopbackBus.port`). Without a peer port the bus answers whoever sent it
the last datagram, so one side can start first and learn the other from its hello
(:meth:`UdpLoopbackBus.hello`). One datagram carries one CAN frame.
"""
from __future__ import annotations

import select
import socket
import struct
import time

import can

_HEADER = struct.Struct('<dIBB')      # timestamp, arbitration id, flags, dlc
_EXTENDED, _REMOTE, _ERROR = 1, 2, 4
_HELLO = b'backlash_udp hello'


def parse_channel(channel: str) -> tuple[int, int | None]:
    """``'LOCAL[:PEER]'`` as (local port, peer port or None)."""
    try:
        parts = [int(p) for p in str(channel).split(':')]
        if len(parts) not in (1, 2) or not all(0 <= p < 65536 for p in parts):
            raise ValueError
    except ValueError:
        raise ValueError(f'backlash_udp channel {channel!r}: expected LOCAL_PORT or '
                         'LOCAL_PORT:PEER_PORT (UDP ports on 127.0.0.1)') from None
    return parts[0], parts[1] if len(parts) == 2 else None


class UdpLoopbackBus(can.BusABC):
    """Point-to-point CAN frames over UDP on 127.0.0.1 (see the module docstring)."""

    def __init__(self, channel: str, receive_own_messages: bool = False, **kwargs):
        local, peer = parse_channel(channel)
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind(('127.0.0.1', local))
        # Two threads read this socket (python-can's notifier and, at start, wait_for_peer):
        # both may see it readable for one datagram, and a blocking recvfrom would then wait
        # for the next one for ever (a bridge stuck in its constructor, seen in CI).
        self._sock.setblocking(False)
        self.port = self._sock.getsockname()[1]
        self._peer = None if peer is None else ('127.0.0.1', peer)
        self.channel_info = f'UDP 127.0.0.1:{self.port} -> {peer if peer else "(learned)"}'
        super().__init__(channel=channel, **kwargs)

    @property
    def has_peer(self) -> bool:
        return self._peer is not None

    def hello(self) -> None:
        """Tell the peer where this side listens (it learns the address from the datagram)."""
        if self._peer is not None:
            self._sendto(_HELLO, self._peer, 1.0)

    def wait_for_peer(self, timeout: float) -> bool:
        """Wait until a datagram (a hello or a frame) has told this side its peer."""
        deadline = time.monotonic() + timeout
        while self._peer is None and time.monotonic() < deadline:
            self._recv_internal(min(0.05, max(0.0, deadline - time.monotonic())))
        return self._peer is not None

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        peer = self._peer
        if peer is None:
            raise can.CanOperationError('backlash_udp: no peer yet (it has not said hello)')
        flags = ((_EXTENDED if msg.is_extended_id else 0) | (_REMOTE if msg.is_remote_frame else 0)
                 | (_ERROR if msg.is_error_frame else 0))
        data = bytes(msg.data)
        self._sendto(_HEADER.pack(time.time(), msg.arbitration_id, flags, msg.dlc) + data, peer,
                     1.0 if timeout is None else timeout)

    def _sendto(self, packet: bytes, peer: tuple[str, int], timeout: float) -> None:
        """Send to ``peer`` on the non-blocking socket, waiting up to ``timeout`` s for room to
        send."""
        try:
            self._sock.sendto(packet, peer)
        except BlockingIOError:
            if not select.select([], [self._sock], [], timeout)[1]:
                raise can.CanOperationError('backlash_udp: send buffer full') from None
            self._sock.sendto(packet, peer)

    def _recv_internal(self, timeout: float | None):
        ready, _, _ = select.select([self._sock], [], [], timeout)
        if not ready:
            return None, False
        try:
            packet, address = self._sock.recvfrom(256)
        except (BlockingIOError, InterruptedError):
            return None, False              # the other reader took it
        except ConnectionRefusedError:
            return None, False              # an ICMP error of an earlier send: no frame
        if self._peer is None or packet == _HELLO:
            self._peer = address
        if packet == _HELLO or len(packet) < _HEADER.size:
            return None, False
        stamp, arbitration_id, flags, dlc = _HEADER.unpack_from(packet)
        msg = can.Message(timestamp=stamp, arbitration_id=arbitration_id,
                          is_extended_id=bool(flags & _EXTENDED),
                          is_remote_frame=bool(flags & _REMOTE),
                          is_error_frame=bool(flags & _ERROR), dlc=dlc,
                          data=packet[_HEADER.size:], channel=self.channel_info)
        return msg, False

    def fileno(self) -> int:
        return self._sock.fileno()

    def shutdown(self) -> None:
        super().shutdown()
        self._sock.close()
