"""Shared fixtures: the default configuration and its nominal model."""
import json
from pathlib import Path

import pytest

from backlash_control.params import load_config

ROOT = Path(__file__).resolve().parent.parent
CONFIG = ROOT / 'config' / 'testbench.yaml'


#: Fixtures that start the package's processes over DDS (the per-module ones record a run once).
ROS_FIXTURES = {'spawn', 'ros_env', 'recorded', 'retuned', 'identified'}


def _shared_run(item):
    """The expensive module-scoped fixture ``item`` uses (one its module names in
    ``SHARED_FIXTURES``: a run recorded once for the module's tests), or None."""
    shared = getattr(item.module, 'SHARED_FIXTURES', ())
    return next((name for name in shared if name in getattr(item, 'fixturenames', ())), None)


def pytest_collection_modifyitems(items):
    """Every test that starts processes on a ROS domain of its own is a ``ros`` test.

    Under pytest-xdist (``--dist loadgroup``) the tests that share an expensive module-scoped
    fixture (:func:`_shared_run`) run in one worker, so that it is made once; and the ``ros``
    tests are handed out first, those groups before the rest, since they take longest."""
    for item in items:
        if ROS_FIXTURES & set(getattr(item, 'fixturenames', ())):
            item.add_marker(pytest.mark.ros)
        shared = _shared_run(item)
        if shared:
            item.add_marker(pytest.mark.xdist_group(f'{item.module.__name__}.{shared}'))
    order = {id(item): i for i, item in enumerate(items)}
    items.sort(key=lambda item: (item.get_closest_marker('ros') is None,
                                 item.get_closest_marker('xdist_group') is None, order[id(item)]))


@pytest.fixture(scope='session')
def config():
    return load_config(CONFIG)


@pytest.fixture(scope='session')
def model(config):
    return config.model


# ----------------------------------------------------------------- processes on an isolated domain
import itertools  # noqa: E402
import os  # noqa: E402
import random  # noqa: E402
import shutil  # noqa: E402
import signal  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import textwrap  # noqa: E402
import time  # noqa: E402
import weakref  # noqa: E402

#: Domains a run that chooses its own takes first (DomainClaim: the lowest free one); the tests'
#: own domains lie above them.
FREE_DOMAINS = 10
#: ROS domains 0-101 use Fast DDS's default ports below the ephemeral range.
LAST_DOMAIN = 101


def _worker_domains():
    """The domains of this test process: its share of FREE_DOMAINS..LAST_DOMAIN among the
    pytest-xdist workers (none: all of them), in turn, so two workers never share a domain."""
    worker = os.environ.get('PYTEST_XDIST_WORKER', '')
    count = int(os.environ.get('PYTEST_XDIST_WORKER_COUNT', '1'))
    index = int(worker[2:]) if worker.startswith('gw') else 0
    span = (LAST_DOMAIN + 1 - FREE_DOMAINS) // count
    first = FREE_DOMAINS + index * span
    # another run of the suite starts elsewhere
    start = random.Random(os.getpid()).randrange(span)
    return itertools.cycle([first + (start + i) % span for i in range(span)])


_domains = _worker_domains()


def ros_domain() -> str:
    """The next ROS domain of this test process (for ROS_DOMAIN_ID)."""
    return str(next(_domains))


def isolated_env(**extra) -> dict:
    """This environment on a ROS domain of its own, discovery limited to this host, in the DDS
    environment the package's own processes take (backlash_control.ros.dds), so that a test's
    helper scripts discover and are discovered as the nodes are."""
    from backlash_control.ros.dds import dds_environment
    return dds_environment(dict(os.environ, ROS_DOMAIN_ID=ros_domain(),
                                ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', MPLBACKEND='Agg',
                                **extra))


def bin_path(name):
    """A console script of this environment (backlash-testbench, plant_node, ...)."""
    return shutil.which(name, path=str(Path(sys.executable).parent)) or name


class Spawned:
    """Processes started by one test, each in its own session, all stopped at teardown.

    They run in ``cwd`` (a temporary folder), so a run's default ``bags/`` lands there, not in
    the repository.
    """

    def __init__(self, env, cwd):
        self.env = env
        self.cwd = cwd
        self.procs = []

    def popen(self, args, **kwargs):
        kwargs.setdefault('cwd', self.cwd)
        p = subprocess.Popen(args, env=self.env, start_new_session=True,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kwargs)
        self.procs.append(p)
        return p

    def run(self, args, timeout=240):
        p = self.popen(args)
        try:
            out, err = p.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.stop_all()
            out, err = p.communicate()
            raise AssertionError(f'{args} did not finish in {timeout} s:\n{err[-3000:]}') \
                from None
        return subprocess.CompletedProcess(args, p.returncode, out, err)

    def stop_all(self):
        from backlash_control.tools.soak import process_tree
        # the launcher's nodes run in process groups of their own (a terminal's Ctrl-C reaches
        # the launcher alone): every descendant, noted before anything is stopped
        descendants = {q for p in self.procs for q in process_tree(p.pid) if q != p.pid}
        for p in self.procs:
            for sig in (signal.SIGINT, signal.SIGKILL):
                try:
                    os.killpg(p.pid, sig)
                except ProcessLookupError:
                    break
                try:
                    p.wait(10)
                    break
                except subprocess.TimeoutExpired:
                    continue
        # every descendant too: a node whose launcher was killed must not survive the test
        for p in self.procs:
            try:
                os.killpg(p.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        for q in descendants:
            try:
                os.kill(q, signal.SIGKILL)
            except ProcessLookupError:
                pass


@pytest.fixture
def ros_env():
    """An environment on a ROS domain of its own, discovery limited to this host."""
    return isolated_env()


@pytest.fixture
def spawn(ros_env, tmp_path_factory):
    s = Spawned(ros_env, tmp_path_factory.mktemp('cwd'))
    yield s
    s.stop_all()


#: Per pipe (its file object): what wait_for_line read past the line it waited for, and its
#: decoder (not per fd: a closed pipe's fd number is reused by the next).
_UNREAD: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def wait_for_line(stream, needle, timeout):
    """Read ``stream`` (a child's pipe) until a line contains ``needle``; return everything read.

    Reads the pipe itself (``os.read``), not the file object's ``readline``: that one buffers
    whatever came with the line, and ``select`` then waited on an empty pipe for a line already
    in the buffer (two lines written together: the preflight's, then 'the loop is closed').
    What came after the line is kept for the next call on the same pipe."""
    import codecs
    import selectors
    fd = stream.fileno()
    seen, decoder = _UNREAD.pop(stream, ('', codecs.getincrementaldecoder('utf-8')('replace')))
    sel = selectors.DefaultSelector()
    sel.register(fd, selectors.EVENT_READ)
    deadline = time.monotonic() + timeout
    try:
        while needle not in seen:
            left = deadline - time.monotonic()
            if left <= 0 or not sel.select(left):
                raise AssertionError(f'no {needle!r} within {timeout} s; got:\n{seen[-2000:]}')
            chunk = os.read(fd, 65536)
            if not chunk:
                raise AssertionError(f'stream closed before {needle!r}; got:\n{seen[-2000:]}')
            seen += decoder.decode(chunk)
    finally:
        sel.close()
    end = seen.find('\n', seen.index(needle))
    end = len(seen) if end < 0 else end + 1
    _UNREAD[stream] = (seen[end:], decoder)
    return seen[:end]


def children_of(pid):
    """PIDs whose parent is ``pid`` (from /proc)."""
    out = []
    for d in os.listdir('/proc'):
        if d.isdigit():
            try:
                with open(f'/proc/{d}/stat') as f:
                    fields = f.read().rsplit(')', 1)[1].split()
                if int(fields[1]) == pid:
                    out.append(int(d))
            except OSError:
                continue
    return out


def cmdline(pid):
    try:
        with open(f'/proc/{pid}/cmdline', 'rb') as f:
            return f.read().replace(b'\0', b' ').decode(errors='replace')
    except OSError:
        return ''


def topic_values(run, topic):
    """The numbers a scalar loop topic of a recorded run carries, in order."""
    from backlash_control.ros.interfaces import LOOP, scalar_value
    iface = next(i for i in LOOP if i.key == topic)
    return [scalar_value(iface, m) for m in run.topics[topic]]


def assert_same_metrics(a, b, rel=1e-9):
    """Two metric dicts agree to rounding (None where a metric is undefined in both)."""
    assert a.keys() == b.keys()
    for k in a:
        if a[k] is None or b[k] is None:
            assert a[k] is None and b[k] is None, k
        else:
            assert a[k] == pytest.approx(b[k], rel=rel, abs=1e-12), k


def assert_watchdog_bit_in_time(message, limit_ms=10.0):
    """A watchdog trip's reason ("no fresh motor_torque_command for X ms (limit L ms; the
    watchdog's previous check Y ms before)") says it tripped past the limit and at the first check
    past it: the check before saw a silence X - Y within the limit. That holds however late the
    checks ran on a loaded machine (how late is `make faults`' figure, not a test's)."""
    from plant_node.safety import SafetySupervisor
    silent_ms, gap_ms = SafetySupervisor.watchdog_trip_times(message)
    # printed to the microsecond
    assert limit_ms < silent_ms and silent_ms - gap_ms <= limit_ms + 0.002, message
    return silent_ms


def trigger_script(service: str) -> str:
    """A script that calls the std_srvs/Trigger ``service`` (waiting for it up to 30 s) and
    prints ``<success> <message>``; asked again while the plant says it cannot check the loop yet
    (``loop_view.UNCHECKED``), as the launcher does."""
    return textwrap.dedent(f'''
        import time
        import rclpy
        from std_srvs.srv import Trigger
        from backlash_control.ros.loop_view import UNCHECKED
        rclpy.init()
        node = rclpy.create_node('trigger')
        client = node.create_client(Trigger, {service!r})
        assert client.wait_for_service(timeout_sec=30), 'no {service}'
        end = time.monotonic() + 30
        while True:
            future = client.call_async(Trigger.Request())
            rclpy.spin_until_future_complete(node, future, timeout_sec=30)
            if not future.result().message.startswith(UNCHECKED) or time.monotonic() > end:
                break
            rclpy.spin_once(node, timeout_sec=0.1)
        print(future.result().success, future.result().message, flush=True)
    ''')


#: The keys of every command's --json output, as they were before its tools were changed to
#: return typed results (test/json_keys.json); BACKLASH_WRITE_JSON_KEYS=1 records them anew.
JSON_KEYS = Path(__file__).with_name('json_keys.json')


def json_keys(value):
    """The keys of a JSON value, nested (a list by its first element), without the values."""
    if isinstance(value, dict):
        return {k: json_keys(v) for k, v in sorted(value.items())}
    if isinstance(value, list):
        return [json_keys(value[0])] if value else []
    return None


def assert_json_keys(name: str, output: dict) -> None:
    """``output`` (a command's --json) has the keys recorded for ``name``, key for key."""
    recorded = json.loads(JSON_KEYS.read_text()) if JSON_KEYS.exists() else {}
    if os.environ.get('BACKLASH_WRITE_JSON_KEYS'):
        recorded[name] = json_keys(output)
        JSON_KEYS.write_text(json.dumps(recorded, indent=1, sort_keys=True) + '\n')
        return
    assert json_keys(output) == recorded[name], f'the --json keys of {name} changed'
