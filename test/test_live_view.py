"""The live view: a run's topics served to the Foxglove app over foxglove-sdk's WebSocket server,
checked with a WebSocket client speaking the Foxglove protocol, as the app does."""
import asyncio
import json
import re
import socket
import struct
import subprocess
import sys

import pytest
import websockets

from backlash_control.ros.interfaces import LOOP, RECORDED
from backlash_control.tools.bag import TYPESTORE
from backlash_control.tools.live_view import DEFAULT_HOST, LiveView
from conftest import ROOT, bin_path, wait_for_line

EXE = bin_path('backlash-testbench')
SUBPROTOCOL = 'foxglove.sdk.v1'
MESSAGE_DATA = 0x01          # the protocol's binary opcode for a message


async def _watch(url: str, topics: set[str], seconds: float):
    """Connect, read the advertised channels, subscribe to ``topics``, collect messages until the
    server goes away or ``seconds`` pass: (channels by topic, [(topic, payload)])."""
    channels, got = {}, []
    async with websockets.connect(url, subprotocols=[SUBPROTOCOL], max_size=None) as ws:
        by_sub = {}
        loop = asyncio.get_running_loop()
        end = loop.time() + seconds
        try:
            while loop.time() < end:
                frame = await asyncio.wait_for(ws.recv(), max(0.1, end - loop.time()))
                if isinstance(frame, str):
                    msg = json.loads(frame)
                    if msg['op'] == 'advertise':
                        new = [c for c in msg['channels'] if c['topic'] in topics]
                        for c in msg['channels']:
                            channels[c['topic']] = c
                        subs = [{'id': len(by_sub) + i + 1, 'channelId': c['id']}
                                for i, c in enumerate(new)]
                        for s, c in zip(subs, new):
                            by_sub[s['id']] = c['topic']
                        if subs:
                            await ws.send(json.dumps({'op': 'subscribe', 'subscriptions': subs}))
                    continue
                if frame[0] == MESSAGE_DATA:
                    sub_id, _log_time = struct.unpack_from('<IQ', frame, 1)
                    got.append((by_sub[sub_id], bytes(frame[13:])))
        except (asyncio.TimeoutError, websockets.ConnectionClosed):
            pass
    return channels, got


def test_a_run_is_watched_live_with_ros2msg_schemas(spawn):
    """`run --foxglove 0`: the loop's channels advertised with their ros2msg schemas, and the
    messages decode with them (the CDR relayed as recorded) into the run's joint states and
    commands."""
    run = spawn.popen([EXE, 'run', '--scenario', 'fig16', '--composed', '--no-record',
                       '--foxglove', '0'])
    seen = wait_for_line(run.stderr, 'live view: ws://', timeout=60)
    url = re.search(r'live view: (ws://\S+)', seen).group(1)
    assert url.startswith(f'ws://{DEFAULT_HOST}:')            # loopback unless asked otherwise
    wanted = {'/joint_states', '/motor_torque_command', '/gear_torque_estimate'}
    channels, got = asyncio.run(_watch(url, wanted, seconds=90))
    run.wait(timeout=120)
    assert run.returncode == 0, run.stderr.read()[-2000:]
    for iface in RECORDED:
        c = channels['/' + iface.key if not iface.topic.startswith('/') else iface.topic]
        assert c['encoding'] == 'cdr' and c['schemaEncoding'] == 'ros2msg'
        assert c['schemaName'] == iface.type
        assert c['schema'] == TYPESTORE.generate_msgdef(iface.type, ros_version=2)[0]
    decoded = {t: [TYPESTORE.deserialize_cdr(p, channels[t]['schemaName']) for tt, p in got
                   if tt == t] for t in wanted}
    assert len(decoded['/joint_states']) > 100, {t: len(v) for t, v in decoded.items()}
    assert all(list(m.name) == ['motor', 'gear', 'load'] for m in decoded['/joint_states'])
    commands = [float(m.effort[0]) for m in decoded['/motor_torque_command']]
    assert commands and max(abs(c) for c in commands) > 0.1      # the loop is driving the motor
    stamps = [m.header.stamp.nanosec + m.header.stamp.sec * 10**9
              for m in decoded['/joint_states']]
    assert stamps == sorted(stamps)                               # in order, as recorded


def _outward_address() -> str | None:
    """This host's address towards the network (no packet is sent), None if only loopback."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.connect(('192.0.2.123', 9))
        except OSError:
            return None
        address = s.getsockname()[0]
    return None if address.startswith('127.') else address


def test_the_live_view_listens_on_loopback_only_by_default():
    outward = _outward_address()
    with LiveView(port=0) as view:
        assert view.host == '127.0.0.1'
        socket.create_connection(('127.0.0.1', view.port), timeout=5).close()
        if outward is None:
            pytest.skip('this host has no address but loopback to try from')
        with pytest.raises(OSError):
            socket.create_connection((outward, view.port), timeout=2).close()
    with LiveView(port=0, host='0.0.0.0') as view:          # the documented way to open it
        socket.create_connection((outward, view.port), timeout=5).close()


def test_a_busy_port_is_a_clear_error():
    with LiveView(port=0) as view:
        with pytest.raises(Exception,
                           match=f'cannot serve the live view on 127.0.0.1:{view.port}'):
            LiveView(port=view.port)


def test_the_layout_names_what_the_run_serves():
    """docs/foxglove_layout.json: every message path is a served topic and a field of its type."""
    layout = json.loads((ROOT / 'docs' / 'foxglove_layout.json').read_text())
    types = {('/' + i.key if not i.topic.startswith('/') else i.topic): i.type for i in RECORDED}
    paths = [p['value'] for cfg in layout['configById'].values() for p in cfg.get('paths', [])]
    paths += [cfg['topicPath'] for cfg in layout['configById'].values() if 'topicPath' in cfg]
    topics = [cfg['topicToRender'] for cfg in layout['configById'].values()
              if 'topicToRender' in cfg]
    assert {'/joint_states', '/motor_torque_command', '/gear_torque_estimate'} <= {
        p.split('.')[0] for p in paths}
    for path in paths:
        topic, field = path.split('.', 1)
        field = field.split('[')[0]
        assert topic in types, path
        fields = [f[0] for f in TYPESTORE.get_msgdef(types[topic]).fields]
        assert field in fields, (path, fields)
    assert all(t in types for t in topics)
    assert {i.topic.lstrip('/') for i in LOOP} >= {p.split('.')[0].lstrip('/') for p in paths
                                                  if not p.startswith('/testbench_status')}


def test_without_foxglove_sdk_the_option_says_what_to_install():
    code = ('import sys; sys.modules["foxglove"] = None\n'
            'from backlash_control.tools.live_view import LiveView\n'
            'from backlash_control.errors import BacklashControlError\n'
            'try:\n    LiveView(port=0)\nexcept BacklashControlError as e:\n    print(e)\n')
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         timeout=60)
    assert 'pip install foxglove-sdk' in out.stdout, out.stderr
