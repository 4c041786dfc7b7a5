"""The bridge's safety supervisor and the CiA 402 drive against the emulated drive (no ROS)."""
import math

import numpy as np
import pytest

from plant_node.safety import SafetySupervisor


def test_nonfinite_commands_are_rejected_counted_and_held():
    s = SafetySupervisor(10.0, 100.0, watchdog_timeout=0.01)
    assert s.command(2.0, now=0.0) == 2.0
    for bad in (math.nan, math.inf, -math.inf):
        assert s.command(bad, now=0.001) == 2.0           # treated as missing: last good held
    assert s.counters.rejected_nonfinite == 3 and s.counters.missing == 3
    assert s.fault is None


def test_over_limit_commands_are_clipped_and_counted():
    s = SafetySupervisor(10.0, 100.0, watchdog_timeout=0.01)
    assert s.command(50.0) == 10.0 and s.command(-1e9) == -10.0
    assert s.counters.limited == 2 and s.fault is None


def test_watchdog_arms_at_the_first_command_and_latches():
    s = SafetySupervisor(10.0, 100.0, watchdog_timeout=0.010)
    for k in range(100):                                  # nothing yet: not armed, zero torque
        assert s.command(None, now=k * 1e-3) == 0.0
    assert s.fault is None
    assert s.command(3.0, now=0.100) == 3.0
    assert s.command(None, now=0.105) == 3.0              # stale but within the timeout: held
    assert s.command(None, now=0.1115) == 0.0             # 11.5 ms without a command: tripped
    assert s.fault.startswith('watchdog')
    assert s.command(4.0, now=0.112) == 0.0               # a fault never clears by itself
    assert s.command(4.0, now=5.0) == 0.0
    assert s.reset().startswith('watchdog') and s.fault is None
    assert s.command(4.0, now=5.001) == 4.0


def test_no_first_command_within_the_timeout_trips_the_watchdog():
    """A controller that died (or never matched) before it commanded anything: the bridge must
    not run on, open loop, for the rest of the run."""
    s = SafetySupervisor(10.0, 100.0, watchdog_timeout=0.010, first_command_timeout=0.5)
    assert not s.check(100.0)                             # not started: nothing is due yet
    s.start(100.0)
    assert not s.check(100.4) and s.command(None, now=100.45) == 0.0 and s.fault is None
    assert s.check(100.6) and 'no motor_torque_command in the first 600 ms' in s.fault
    assert s.reset() and not s.check(200.0)               # re-armed by the next command only
    s.start(300.0)
    s.arrived(1.0, 300.1)                                 # in time: the ordinary watchdog rules
    assert not s.check(300.105) and s.check(300.2) and 'no fresh' in s.fault
    assert "the watchdog's previous check 95.000 ms before" in s.fault   # it ran late, not slow
    assert SafetySupervisor.watchdog_trip_times(s.fault) == (100.0, 95.0)
    late = SafetySupervisor(10.0, 100.0, watchdog_timeout=0.010, first_command_timeout=0.5)
    late.start(0.0)
    assert late.command(None, now=0.51) == 0.0 and 'in the first' in late.fault  # the loop's check


def test_overspeed_trips():
    s = SafetySupervisor(10.0, 100.0, watchdog_timeout=None)
    assert s.command(1.0, speeds=(50.0, math.nan, -99.0)) == 1.0
    assert s.command(1.0, speeds=(101.0, 0.0, 0.0)) == 0.0
    assert 'overspeed' in s.fault and s.counters.faults == [s.fault]


def test_lockstep_supervisor_has_no_watchdog_and_zero_for_missing():
    s = SafetySupervisor(10.0, 100.0, watchdog_timeout=None)
    assert s.command(2.0) == 2.0
    assert s.command(math.nan, now=100.0) == 0.0 and s.fault is None


def test_bad_settings_are_refused():
    with pytest.raises(ValueError):
        SafetySupervisor(0.0, 100.0, None)
    with pytest.raises(ValueError):
        SafetySupervisor(10.0, 100.0, 0.0)
    with pytest.raises(ValueError, match='first_command_timeout'):
        SafetySupervisor(10.0, 100.0, 0.01, math.nan)


# ------------------------------------------------------------------ CiA 402
@pytest.fixture(params=['struct', 'canopen'])
def drive(model, request):
    """The bridge and the emulated drive on a virtual bus, with either PDO path."""
    from plant_node.cia402 import Cia402Backend
    backend = Cia402Backend(model, 1e-3, channel=f'test_{request.node.name[:40]}',
                            pdo_codec=request.param)
    yield backend
    backend.close()


def test_cia402_state_machine_reaches_operation_enabled(drive):
    drive.enable()
    assert drive.transitions == ['SWITCH ON DISABLED', 'READY TO SWITCH ON', 'SWITCHED ON',
                                 'OPERATION ENABLED']
    assert drive.state == 'OPERATION ENABLED'
    assert drive.emulator.state == 'OPERATION ENABLED' and drive.emulator.mode == 10
    assert drive.pdo_path == ('struct codecs' if drive.pdo_codec == 'struct'
                              else 'canopen (can.pdo_codec: canopen)')


def _bus_settled(drive, quiet_s=0.05, limit_s=5.0):
    """The emulated drive's SYNC count once it stops changing: the bring-up's periodic SYNCs may
    still be queued on the bus when enable() returns (a loaded machine delays the drive's
    receive thread), and each would count as one of the test's."""
    import time
    end = time.monotonic() + limit_s
    last, since = drive.emulator.syncs, time.monotonic()
    while time.monotonic() < end:
        time.sleep(0.005)
        if drive.emulator.syncs != last:
            last, since = drive.emulator.syncs, time.monotonic()
        elif time.monotonic() - since >= quiet_s:
            break
    return last


def test_cia402_closes_the_loop_in_cyclic_synchronous_torque(drive, model):
    import time
    drive.enable()
    syncs0 = _bus_settled(drive)
    for _ in range(100):
        drive.write(1.0, 0.0)
        time.sleep(0.002)
    n = _bus_settled(drive) - syncs0
    m = drive.read()
    assert n == 100
    assert m.efforts[0] == pytest.approx(1.0, abs=0.01)           # torque actual, per mille
    assert math.isnan(m.positions[1]) and math.isnan(m.efforts[1])   # gear side not measured
    s = drive.emulator.plant.state()
    assert m.velocities[0] == pytest.approx(s.omega_motor, abs=1e-5)  # 2^20 counts per rev
    assert m.velocities[2] == pytest.approx(s.omega_load, abs=1e-5)
    assert s.omega_load > 1.0                                      # the bench moved


def test_cia402_fault_quick_stop_and_reset(drive):
    import time
    drive.enable()
    drive.emulator.inject_fault()
    drive.write(1.0, 0.0)
    time.sleep(0.02)
    assert drive.faulted() and drive.state == 'FAULT'
    syncs = drive.emulator.syncs
    drive.write(5.0, 0.0)
    time.sleep(0.02)
    assert drive.emulator.plant.applied_torque == 0.0 and drive.emulator.syncs > syncs
    drive.reset()
    assert drive.state == 'OPERATION ENABLED' and not drive.faulted()
    drive.write(0.0, 0.0, enabled=False)
    time.sleep(0.02)
    assert drive.state == 'QUICK STOP ACTIVE'
    drive.write(3.0, 0.0, enabled=False)
    time.sleep(0.02)
    assert drive.emulator.plant.applied_torque == 0.0
    drive.reset()
    assert drive.state == 'OPERATION ENABLED'


def test_both_pdo_paths_carry_the_same_integers(model):
    """canopen's own per-variable PDO path and the struct codecs, each stepping its emulated drive
    in lockstep (one SYNC per write, read after its answer) through the same torque sequence,
    read the same measurements, exactly (the run over DDS differs only by its PDO path)."""
    from plant_node.cia402 import Cia402Backend
    torques = 0.8 * np.sin(np.arange(300) * 0.05) + 0.3
    reads = {}
    for codec in ('struct', 'canopen'):
        drive = Cia402Backend(model, 1e-3, channel=f'test_same_integers_{codec}',
                              pdo_codec=codec, lockstep=True)
        try:
            drive.enable()
            out = []
            for tau in torques:
                drive.write(float(tau), 0.1)
                m = drive.read()
                out.append((*m.positions, *m.velocities, *m.efforts))
            reads[codec] = np.array(out)
        finally:
            drive.close()
    assert reads['struct'].shape == (300, 9)
    assert np.abs(np.diff(reads['struct'][:, 3])).max() > 0        # the motor moved
    np.testing.assert_array_equal(reads['struct'], reads['canopen'])


def test_cia402_a_tpdo_that_does_not_fit_the_mapping_is_named(model):
    """On the struct path a frame of the wrong length is not decoded but named at the next read
    (canopen's own path only logs the error in its receive thread)."""
    import time

    from plant_node.cia402 import Cia402Backend, DriveError
    drive = Cia402Backend(model, 1e-3, channel='test_short_tpdo')
    try:
        drive.enable()
        drive.emulator_network.send_message(0x181, b'\x27\x02')     # TPDO1 is 5 bytes
        time.sleep(0.02)
        with pytest.raises(DriveError, match='PDO 0x181: 2 bytes, the mapping has 5'):
            drive.read()
    finally:
        drive.close()


def test_pdo_codecs_agree_with_canopen_and_refuse_what_they_cannot_carry(model):
    """A frame packed by the codec is the one canopen builds from the same values, and canopen's
    frames unpack to its values; a bit-packed object has no codec, and the reason names it."""
    import canopen

    from plant_node.drive_dictionary import drive_object_dictionary
    from plant_node.pdo_codec import PdoCodec
    node = canopen.LocalNode(1, drive_object_dictionary(1, model.torque_limit))
    canopen.Network().add_node(node)                 # not connected: nothing is sent
    node.tpdo.read(from_od=True)
    node.rpdo.read(from_od=True)
    rpdo, tpdo2 = node.rpdo[1], node.tpdo[2]
    rx, t2 = PdoCodec.from_map(rpdo), PdoCodec.from_map(tpdo2)
    assert rx.indices == (0x6040, 0x6071, 0x2002) and rx.struct.format == '<Hhh'
    rpdo[0x6040].raw, rpdo[0x6071].raw, rpdo[0x2002].raw = 0x000F, -1000, 321
    assert rx.pack({0x6040: 0x000F, 0x6071: -1000, 0x2002: 321}) == bytes(rpdo.data)
    tpdo2[0x6064].raw, tpdo2[0x606C].raw = -2 ** 31, 2 ** 31 - 1
    assert t2.unpack(bytes(tpdo2.data)) == (-2 ** 31, 2 ** 31 - 1)
    with pytest.raises(ValueError, match='PDO 0x281: 7 bytes, the mapping has 8'):
        t2.unpack(bytes(7))
    tpdo1 = node.tpdo[1]
    tpdo1.clear()
    tpdo1.add_variable(0x6041, 0, 16)
    tpdo1.add_variable(0x6061, 0, 4)                  # a nibble: canopen's bit-level path
    with pytest.raises(ValueError, match=r'0x6061:0 \(Modes of operation display\): 4 bits at bit '
                       '16 is not a whole 8-bit field'):
        PdoCodec.from_map(tpdo1)


def test_cia402_unreachable_drive_is_a_clear_error(model):
    from plant_node.cia402 import Cia402Backend, DriveError
    backend = Cia402Backend(model, 1e-3, channel='test_nobody', emulate=False)
    try:
        with pytest.raises(DriveError, match='bring-up failed'):
            backend.enable(timeout=1.0)
    finally:
        backend.close()


def test_command_age_counts_periods_from_sample_to_applied_torque():
    """Age 1 when each command comes from the previous period's sample, as a drive and the twin
    have it; a held command ages; a fresh but old one shows its age; a stranger's is unknown."""
    from plant_node.realtime import CommandAge
    age = CommandAge(remember=3)
    fresh = {1: 1000, 3: 1002, 5: 1003, 6: 999}   # period -> the stamp of the command it applies
    for k in range(7):                   # as the bridge's loop does: sample k out, then apply
        age.sampled(1000 + k, k)
        age.applied(k, fresh.get(k))
    # period 0: nothing yet (not counted); 1: from sample 0; 2: held, 2; 3: from 2; 4: held, 2;
    # 5: fresh but from sample 3; 6: a stamp of no sample kept (remember=3): unknown
    s = age.summary()
    assert age.ages == [1, 2, 1, 2, 2]
    assert s['command_age_p50_periods'] == 2 and s['command_age_max_periods'] == 2
    assert s['command_age_one_fraction'] == 0.4 and s['commands_for_unknown_samples'] == 1
    # every period's age, for the bag: from period 1 on, run-length encoded
    assert s['command_age_first_period'] == 1
    assert s['command_age_runs'] == [[1, 1], [2, 1], [1, 1], [2, 2]]
    assert CommandAge().summary() == {}


def test_a_preflight_says_what_age_and_rate_the_chain_gave_and_whether_that_falls_short():
    """After its first quarter (the chain's warm-up, left out: here no answers at all), commands
    for the previous sample answered 0.4 ms into their period: age 1 throughout, 2.5 kHz held,
    no shortfall. Two periods late, half a period into the next: short of 99 % at age 1, the
    rate held named, and the start check asked at the delay measured."""
    from plant_node.realtime import Preflight
    period = 1e-3
    good = Preflight(20)
    for k in range(-20, 0):
        good.age.sampled(k, k)
        good.sent(k, k * period)
        warm = k < -15
        good.age.applied(k, None if warm or k == -15 else k - 1)
        if not warm:
            good.answered(k - 1, (k - 1) * period + 4e-4)
    s = good.summary(period, unstable_at=lambda periods: pytest.fail('age 1: nothing to check'))
    assert s['warm_up_periods'] == 5 and s['age_one_fraction'] == 1.0 and s['shortfall'] is None
    assert s['rate_held_hz'] == pytest.approx(2500.0)
    late = Preflight(12)
    asked = []
    for k in range(-12, 0):
        late.age.sampled(k, k)
        late.sent(k, k * period)
        late.age.applied(k, k - 2 if k > -11 else None)
        late.answered(k - 2, (k - 2) * period + 1.5e-3)
    s = late.summary(period, unstable_at=lambda periods: asked.append(periods) or 'unstable')
    assert s['age_one_fraction'] == 0.0 and asked == [2]
    assert s['shortfall'].startswith("the previous sample's command in 0.0 % of 7 periods at "
                                     '1,000 Hz')
    assert 'about 667 Hz' in s['shortfall']
    assert s['shortfall'].endswith('at the delay measured (2 periods, p99) unstable')
    assert 'cannot_hold' not in s
    # answers 1.5 ms after their sample: later than a 1 ms watchdog allows, so the run would trip
    # it; the rate held and the profile to use, in one line
    s = late.summary(period, watchdog_s=1e-3)
    assert s['cannot_hold'].startswith('this machine holds about 667 Hz in this layout, not '
                                       '1,000 Hz')
    assert 'config/bench.yaml' in s['cannot_hold']
    assert 'cannot_hold' not in late.summary(period, watchdog_s=10e-3)
