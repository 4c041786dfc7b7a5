"""A tool's place on the ROS graph: the domain a run holds, and a tool's own context (one node and
its executor, in the DDS environment of :mod:`backlash_control.ros.dds`) for the command-line
tools (param, replay, identify --apply).
"""
from __future__ import annotations

import fcntl
import os
import tempfile
from collections.abc import MutableMapping
from contextlib import contextmanager
from pathlib import Path

from ..errors import BacklashControlError
from ..ros.dds import apply_dds_environment


@contextmanager
def tool_session(node_name: str):
    """A command-line tool's own ROS context: one node and its executor, discovery kept to this
    host unless the user chose otherwise, Python's own SIGINT handling (Ctrl-C raises
    KeyboardInterrupt); everything is torn down on exit."""
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    from ..ros.executable import make_executor
    apply_dds_environment()
    context = rclpy.Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node(node_name, context=context)
    executor = make_executor(context)
    executor.add_node(node)
    try:
        yield node, executor
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)


#: Domains a run may take when the user did not choose one (0-101 use the default ports).
DOMAINS = range(0, 102)
LOCK_DIR = Path(tempfile.gettempdir()) / 'backlash_control-domains'


class DomainClaim:
    """A ROS domain held by one run on this host, so that two runs never hear each other.

    With ``ROS_DOMAIN_ID`` set, that domain is claimed, and a second run on it is refused while the
    first holds it; without, the first domain no other run holds is taken (0 when only one run is
    going, as ROS tools expect) and put into ``os.environ``. The claim is an exclusive ``flock`` on
    a file per domain: the kernel drops it when the run's process ends, however it ends.
    """

    def __init__(self, env: MutableMapping[str, str] | None = None):
        self._env: MutableMapping[str, str] = os.environ if env is None else env
        env = self._env
        chosen = env.get('ROS_DOMAIN_ID', '').strip()
        self.chosen_by_user = bool(chosen)
        LOCK_DIR.mkdir(parents=True, exist_ok=True)
        self._fd: int | None = None
        if self.chosen_by_user:
            try:
                domain = int(chosen)
            except ValueError:
                raise BacklashControlError(f'ROS_DOMAIN_ID={chosen!r} is not a number') from None
            if not self._try(domain):
                raise BacklashControlError(
                    f'ROS_DOMAIN_ID={domain} is taken by another backlash-testbench run on this '
                    f'host (pid {self._holder(domain)}); wait for it, choose another domain, or '
                    'unset ROS_DOMAIN_ID to take a free one')
        else:
            free = next((d for d in DOMAINS if self._try(d)), None)
            if free is None:
                raise BacklashControlError(f'no free ROS domain among {DOMAINS.start}-'
                                           f'{DOMAINS.stop - 1}: too many runs on this host')
            domain = free
        self.domain = domain
        env['ROS_DOMAIN_ID'] = str(domain)

    def _path(self, domain: int) -> Path:
        return LOCK_DIR / f'domain-{domain}.lock'

    def _try(self, domain: int) -> bool:
        fd = os.open(self._path(domain), os.O_RDWR | os.O_CREAT, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            return False
        os.ftruncate(fd, 0)
        os.write(fd, str(os.getpid()).encode())
        self._fd = fd
        return True

    def _holder(self, domain: int) -> str:
        try:
            return self._path(domain).read_text().strip() or '?'
        except OSError:
            return '?'

    def release(self) -> None:
        """Drop the claim; a domain this claim chose leaves the environment again (the next run
        of the same process chooses afresh)."""
        if self._fd is not None:
            os.close(self._fd)          # closing drops the flock
            self._fd = None
            if not self.chosen_by_user:
                self._env.pop('ROS_DOMAIN_ID', None)

    def __enter__(self) -> 'DomainClaim':
        return self

    def __exit__(self, *exc) -> None:
        self.release()
