"""Watch a run live in the Foxglove app: the run's topics served over foxglove-sdk's WebSocket
server, relaying the serialized messages the launcher's bag tap already receives (CDR as it
travelled, never re-encoded), each channel with its ``ros2msg`` schema from the ROS 2 Jazzy type
store.

The server listens on the loopback interface unless the user names another host
(``--foxglove-host``): a live view of a bench is not for the whole network by default. Messages
are logged with the wall-clock time they reached the launcher, so the app's timeline is the run's
real time (the bag keeps the sample time).

Every topic a run records has its channel before the server accepts a client, so a client sees
them all in its first advertisement: once in CI, with channels added while the client was
subscribing (foxglove-sdk 0.30), one channel (``/joint_states``) delivered nothing for a whole
run while the others did.
"""
from __future__ import annotations

import time

from ..errors import BacklashControlError

#: Foxglove's usual WebSocket port.
DEFAULT_PORT = 8765
DEFAULT_HOST = '127.0.0.1'


class LiveView:
    """A Foxglove WebSocket server and one channel per topic; ``write`` relays one message.

    Parameters
    ----------
    port : int
        TCP port (0: any free one; :attr:`port` says which).
    host : str
        Interface to listen on (default loopback).

    Its channels are the recorded topics (:data:`~backlash_control.ros.interfaces.RECORDED`), all
    open before it serves; a sweep's runs share the server and its channels.
    """

    def __init__(self, port: int = DEFAULT_PORT, host: str = DEFAULT_HOST):
        try:
            import foxglove
        except ImportError:
            raise BacklashControlError('the live view needs foxglove-sdk, which is not installed '
                                       'here: pip install foxglove-sdk (it has no rosdep key)'
                                       ) from None

        from .bag import TYPESTORE
        self._foxglove = foxglove
        self._typestore = TYPESTORE
        self._context = foxglove.Context()
        from ..ros.interfaces import RECORDED
        self._channels = {_channel_name(i.topic): self._open_channel(i.topic, i.type)
                          for i in RECORDED}
        try:
            self._server = foxglove.start_server(name='backlash_control', host=host, port=port,
                                                 context=self._context)
        except Exception as exc:  # noqa: BLE001 - the SDK raises its own error for a busy port
            raise BacklashControlError(f'cannot serve the live view on {host}:{port}: '
                                       f'{exc}') from None
        self.host = host
        self.port = int(self._server.port)

    @property
    def url(self) -> str:
        return f'ws://{self.host}:{self.port}'

    def _open_channel(self, topic: str, msgtype: str):
        """The channel of ``topic``, with its ``ros2msg`` schema."""
        definition, _ = self._typestore.generate_msgdef(msgtype, ros_version=2)
        schema = self._foxglove.Schema(name=msgtype, encoding='ros2msg',
                                       data=definition.encode())
        return self._foxglove.Channel(_channel_name(topic), schema=schema,
                                      message_encoding='cdr', context=self._context)

    def write(self, topic: str, log_time_ns: int, data: bytes) -> None:
        """Relay one serialized message (the bag's log time is the sample's; the view's is now)."""
        channel = self._channels.get(_channel_name(topic))
        if channel is not None:
            channel.log(bytes(data), log_time=time.time_ns())

    def close(self) -> None:
        self._server.stop()

    def __enter__(self) -> 'LiveView':
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _channel_name(topic: str) -> str:
    """A topic's channel name: absolute, as the Foxglove app lists topics."""
    return topic if topic.startswith('/') else '/' + topic
