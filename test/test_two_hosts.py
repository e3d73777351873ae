"""The game on another machine: telemetry and DDS across two hosts, as two network namespaces.

The test makes two namespaces joined by a veth pair (10.231.0.1/24 and
10.231.0.2/24, addresses that exist only inside them) and deletes them in a
``finally``; it skips, saying why, where the machine cannot create them.
"""

import os
from pathlib import Path
import shutil
import subprocess
import sys

import pytest

REPOSITORY = Path(__file__).resolve().parent.parent
ADDRESS_A, ADDRESS_B = '10.231.0.1', '10.231.0.2'
#: Bound on every wait for a child process [s]; no assertion is on time.
WAIT = 45.0

RECEIVER = r'''
import sys, time
from parallel_platform.driving.telemetry import TelemetryReceiver, make_decoder
address, port, expected = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
chosen = TelemetryReceiver(make_decoder('beamng'), address=address, port=port,
                           allow_non_loopback=True, fade_time=0.01, stale_after=1e3)
default = TelemetryReceiver(make_decoder('beamng'), port=port + 1)
print('ready', chosen.address, chosen.port, default.address, default.port, flush=True)
deadline = time.monotonic() + 40.0
while chosen.accepted < expected and time.monotonic() < deadline:
    chosen.poll(time.monotonic())
    time.sleep(0.005)
chosen.poll(time.monotonic())
time.sleep(0.05)
motion = chosen.poll(time.monotonic())
default.poll(time.monotonic())
print('result', chosen.accepted, default.received, *motion.specific_force,
      *motion.angular_velocity, flush=True)
'''

SENDER = r'''
import socket, struct, sys
address, port, count = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
packet = bytearray(88)
packet[0:4] = b'BNG1'
struct.pack_into('<3f', packet, 28, 1.0, 2.0, 0.5)     # accX (right), accY (forward), accZ
struct.pack_into('<3f', packet, 64, 0.1, -0.2, 0.3)    # roll, pitch, yaw rate
with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sender:
    for _ in range(count):
        sender.sendto(bytes(packet), (address, port))
# The loopback-bound default receiver's port on the interface: nobody listens there.
with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
    probe.settimeout(10.0)
    probe.connect((address, port + 1))
    probe.send(bytes(packet))
    try:
        probe.recv(16)
        print('answered', flush=True)
    except ConnectionRefusedError:
        print('refused', flush=True)
'''

LISTENER = r'''
import sys, time
import rclpy
from std_msgs.msg import String
rclpy.init()
node = rclpy.create_node('two_hosts_listener')
heard = []
node.create_subscription(String, 'two_hosts', lambda message: heard.append(message.data), 10)
deadline = time.monotonic() + 40.0
while not heard and time.monotonic() < deadline:
    rclpy.spin_once(node, timeout_sec=0.1)
print('heard', heard[0] if heard else '', flush=True)
node.destroy_node()
rclpy.shutdown()
'''

TALKER = r'''
import sys, time
import rclpy
from std_msgs.msg import String
rclpy.init()
node = rclpy.create_node('two_hosts_talker')
publisher = node.create_publisher(String, 'two_hosts', 10)
deadline = time.monotonic() + 40.0
while time.monotonic() < deadline:
    publisher.publish(String(data=sys.argv[1]))
    rclpy.spin_once(node, timeout_sec=0.1)
node.destroy_node()
rclpy.shutdown()
'''


def _ip_binary():
    return shutil.which('ip') or next(
        (path for path in ('/usr/sbin/ip', '/sbin/ip') if os.path.exists(path)), None)


def _ip(*arguments):
    return subprocess.run([_ip_binary(), *arguments], capture_output=True, text=True,
                          timeout=WAIT)


@pytest.fixture(scope='module')
def namespaces():
    """Two namespaces ``(a, b)`` joined by a veth pair; deleted afterwards, whatever happens."""
    if _ip_binary() is None:
        pytest.skip('iproute2 (ip) is not installed: cannot create network namespaces')
    if os.geteuid() != 0:
        pytest.skip('creating network namespaces needs root (CAP_SYS_ADMIN, CAP_NET_ADMIN)')
    tag = f'{os.getpid() % 1000000}'
    name_a, name_b = f'pp2h_a{tag}', f'pp2h_b{tag}'
    created = []
    try:
        for name in (name_a, name_b):
            result = _ip('netns', 'add', name)
            if result.returncode != 0:
                pytest.skip(f'cannot create a network namespace: {result.stderr.strip()}')
            created.append(name)
        commands = [
            ('link', 'add', f'pp2ha{tag}', 'netns', name_a, 'type', 'veth',
             'peer', 'name', f'pp2hb{tag}', 'netns', name_b)]
        for name, device, address in ((name_a, f'pp2ha{tag}', ADDRESS_A),
                                      (name_b, f'pp2hb{tag}', ADDRESS_B)):
            commands += [('-n', name, 'link', 'set', 'lo', 'up'),
                         ('-n', name, 'address', 'add', f'{address}/24', 'dev', device),
                         ('-n', name, 'link', 'set', device, 'up', 'multicast', 'on'),
                         ('-n', name, 'route', 'add', '224.0.0.0/4', 'dev', device)]
        for command in commands:
            result = _ip(*command)
            assert result.returncode == 0, f'ip {" ".join(command)}: {result.stderr.strip()}'
        yield name_a, name_b
    finally:
        for name in reversed(created):
            _ip('netns', 'delete', name)


def _start(namespace, code, *arguments, environment=None):
    env = dict(os.environ, **(environment or {}))
    env.pop('ROS_STATIC_PEERS', None)
    env.update(environment or {})
    return subprocess.Popen([_ip_binary(), 'netns', 'exec', namespace, sys.executable, '-c',
                             code, *map(str, arguments)], cwd=REPOSITORY, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _finish(process):
    try:
        out, err = process.communicate(timeout=WAIT)
    except subprocess.TimeoutExpired:
        process.kill()
        out, err = process.communicate()
    return out, err


def test_telemetry_from_the_other_host_on_the_chosen_address_only(namespaces):
    name_a, name_b = namespaces
    port, count = 4444, 20
    receiver = _start(name_b, RECEIVER, ADDRESS_B, port, count)
    try:
        ready = receiver.stdout.readline().split()
        assert ready[:5] == ['ready', ADDRESS_B, str(port), '127.0.0.1', str(port + 1)], (
            ready, receiver.stderr.read() if not ready else '')
        sender = _start(name_a, SENDER, ADDRESS_B, port, count)
        sent_out, sent_err = _finish(sender)
        out, err = _finish(receiver)
    finally:
        receiver.kill()
    assert sender.returncode == 0, sent_err
    # The loopback default does not listen on the interface: the game's datagram is refused.
    assert sent_out.split() == ['refused']
    assert receiver.returncode == 0, err
    result = out.split()
    assert result[0] == 'result'
    accepted, default_received = int(result[1]), int(result[2])
    assert (accepted, default_received) == (count, 0)
    values = [float(value) for value in result[3:]]
    # BeamNG: [accY, -accX, accZ + g] and the rates as sent (float32).
    assert values[:3] == pytest.approx([2.0, -1.0, 0.5 + 9.80665], abs=1e-6)
    assert values[3:] == pytest.approx([0.1, -0.2, 0.3], abs=1e-6)


@pytest.mark.parametrize('discovery', ['subnet', 'static_peers'])
def test_dds_graph_spans_the_two_hosts(namespaces, discovery):
    name_a, name_b = namespaces
    domain = os.environ.get('ROS_DOMAIN_ID', '77')

    def settings(peer):
        environment = {'ROS_DOMAIN_ID': domain, 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET'}
        if discovery == 'static_peers':
            environment['ROS_STATIC_PEERS'] = peer
        return environment

    listener = _start(name_b, LISTENER, environment=settings(ADDRESS_A))
    talker = _start(name_a, TALKER, f'from {ADDRESS_A}', environment=settings(ADDRESS_B))
    try:
        out, err = _finish(listener)
    finally:
        talker.kill()
        _finish(talker)
        listener.kill()
    assert listener.returncode == 0, err
    assert out.strip() == f'heard from {ADDRESS_A}', err
