"""Interoperability of :class:`NetFTServer` with public Net F/T clients from PyPI.

Skipped unless the client package is importable (neither is a project dependency):

* ``pynetft`` (2.1.3 tried): ``pynetft.Client(pynetft.Config(sensor_host, rdt_port,
  calibration_override=pynetft.Calibration(...)))``, ``client.samples(timeout)``,
  ``client.bias()``, ``client.health()``. With ``calibration_override`` it skips its HTTP
  calibration discovery, so the UDP emulator is enough.
* ``NetFT`` (2.0.1 tried): ``NetFT.Sensor(ip)`` (port fixed to 49152: the server test re-points
  its socket; the virtual-cell test reads ``surftrack-virtual-cell`` on its default ports with no
  flag at all), ``getMeasurement()`` returns raw counts.
"""

from __future__ import annotations

import contextlib
import json
import socket
import subprocess
import sys

import pytest

from surftrack_env.devices import MOTION_PORT, NETFT_PORT, STATE_PORT, NetFTServer, SensorFaults

WRENCH = (1.5, -2.0, 12.0, 0.1, -0.2, 0.05)  # N, N·m
COUNTS = (15_000, -20_000, 120_000, 10_000, -20_000, 5_000)  # OptoForce default scaling


def test_pynetft_reads_our_server():
    pynetft = pytest.importorskip("pynetft")
    cal = pynetft.Calibration(
        counts_per_force_unit=10_000.0,
        counts_per_torque_unit=100_000.0,
        force_unit=pynetft.ForceUnit.NEWTON,
        torque_unit=pynetft.TorqueUnit.NEWTON_METER,
    )
    # pynetft is an ATI client: its bias() sends data 0, which an OptoForce DAQ reads as
    # "bias off"; serve ATI bias semantics here.
    with NetFTServer(
        source=lambda: WRENCH, period_ms=2, filter_code=0, bias_mode="ati", lifetime_s=10
    ) as srv:
        host, port = srv.address
        config = pynetft.Config(
            sensor_host=host, rdt_port=port, calibration_override=cal, receive_timeout=0.5
        )
        with pynetft.Client(config) as client:
            samples = client.samples(timeout=1.0)
            first = [next(samples) for _ in range(5)]
            for s in first:
                assert s.raw_wrench == COUNTS
                assert s.force == pytest.approx(WRENCH[:3])
                assert s.torque == pytest.approx(WRENCH[3:])
                assert s.status == 0
            seqs = [s.rdt_sequence for s in first]
            assert seqs == sorted(seqs)
            client.bias()
            for _ in range(200):
                s = next(samples)
                if abs(s.force[2]) < 1e-3:
                    break
            assert s.force == pytest.approx((0, 0, 0), abs=1e-3)
            srv.faults = SensorFaults(drop_every=2, garbage_every=3)
            for _ in range(20):
                next(samples)
            health = client.health()
            assert health.lost_count >= 5
            assert health.malformed_count >= 3


def test_netft_reads_our_server():
    netft = pytest.importorskip("NetFT")
    with NetFTServer(source=lambda: WRENCH, period_ms=2, filter_code=0, lifetime_s=10) as srv:
        sensor = netft.Sensor("127.0.0.1")  # connects a UDP socket to 49152; nothing is sent
        try:
            sensor.sock.connect(srv.address)  # re-point it at the test server
            sensor.sock.settimeout(1.0)
            assert tuple(sensor.getMeasurement()) == COUNTS  # raw counts, unscaled
            sensor.startStreaming(handler=False)
            assert [tuple(sensor.receive()) for _ in range(3)] == [COUNTS] * 3
            sensor.send(0)  # stop
        finally:
            sensor.sock.close()


def _busy_ports() -> list[str]:
    """The standard device ports that something on this machine already holds."""
    busy = []
    for kind, port, name in (
        (socket.SOCK_DGRAM, NETFT_PORT, f"{NETFT_PORT}/udp"),
        (socket.SOCK_STREAM, MOTION_PORT, f"{MOTION_PORT}/tcp"),
        (socket.SOCK_STREAM, STATE_PORT, f"{STATE_PORT}/tcp"),
    ):
        with socket.socket(socket.AF_INET, kind) as s:
            if kind == socket.SOCK_STREAM:
                s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                busy.append(name)
    return busy


def test_netft_reads_the_virtual_cell_on_its_default_ports(tmp_path):
    """``surftrack-virtual-cell`` with no port flag is where a standard client looks (49152)."""
    netft = pytest.importorskip("NetFT")
    from _driver_fixtures import short_profile

    busy = _busy_ports()
    if busy:
        pytest.skip(f"standard device ports in use on this machine: {', '.join(busy)}")
    csv = tmp_path / "short.csv"
    short_profile(4.0).to_csv(csv)
    cmd = [sys.executable, "-m", "surftrack_env.devices.virtual_cell", "--profile", str(csv)]
    cmd += ["--duration", "30", "--log-level", "WARNING"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()
        if not line:  # exited before serving
            err = proc.communicate(timeout=10)[1]
            if "cannot bind" in err:  # taken between the probe and the bind
                pytest.skip(f"standard device ports taken meanwhile: {err.strip()}")
            raise AssertionError(f"surftrack-virtual-cell failed: {err}")
        info = json.loads(line)
        assert (info["sensor"], info["motion"], info["state"]) == (
            NETFT_PORT,
            MOTION_PORT,
            STATE_PORT,
        )
        sensor = netft.Sensor("127.0.0.1")  # the client's own port: 49152, no flag
        try:
            sensor.sock.settimeout(2.0)
            counts = tuple(sensor.getMeasurement())
            assert len(counts) == 6 and any(counts)  # the free tool's weight and offset
            # default OptoForce scaling 10 000 counts/N: a few N on the resting tool
            assert 0.1 < abs(counts[2]) / 10_000.0 < 100.0
            sensor.startStreaming(handler=False)
            assert all(len(sensor.receive()) == 6 for _ in range(3))
            sensor.send(0)  # stop
        finally:
            sensor.sock.close()
        proc.send_signal(2)
        err = proc.communicate(timeout=20)[1]
    finally:
        if proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                proc.kill()
            proc.communicate(timeout=5)
    assert proc.returncode == 0, err
