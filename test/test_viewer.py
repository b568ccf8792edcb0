"""The Foxglove live view, received by a WebSocket client on loopback speaking Foxglove's protocol:
the server advertises every channel, a subscription gets its messages as binary frames. In
process (FoxgloveView) and from a vo_node replaying a bag with foxglove.enabled."""
import json
import socket
import struct
import subprocess
import time

import numpy as np
import pytest

from sginit_ros.viewer import TOPICS, FoxgloveView

SUBPROTOCOL = "foxglove.sdk.v1"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Client:
    """Connects, subscribes to every advertised channel and counts the messages per topic."""

    def __init__(self, port: int, timeout: float = 30.0):
        from websockets.sync.client import connect

        end = time.monotonic() + timeout
        while True:
            try:
                # legacy=True: a connection held open across calls, not a with-block
                self.ws = connect(f"ws://127.0.0.1:{port}", subprotocols=[SUBPROTOCOL], open_timeout=2, legacy=True)
                break
            except OSError:
                if time.monotonic() > end:
                    raise
                time.sleep(0.2)
        self.topics, self.counts, self.subscribed = {}, {}, set()

    def pump(self, until, timeout: float) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end and not until():
            try:
                msg = self.ws.recv(timeout=0.2)
            except TimeoutError:
                continue
            if isinstance(msg, str):
                data = json.loads(msg)
                if data.get("op") == "advertise":
                    new = [c for c in data["channels"] if c["id"] not in self.subscribed]
                    for c in new:
                        self.topics[c["id"]] = c["topic"]
                        self.subscribed.add(c["id"])
                    if new:
                        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                            {"id": c["id"], "channelId": c["id"]} for c in new]}))
            elif msg[0] == 0x01:  # message data: opcode, subscription id, log time, payload
                (sub,) = struct.unpack("<I", msg[1:5])
                topic = self.topics.get(sub)
                self.counts[topic] = self.counts.get(topic, 0) + 1
        return until()

    def close(self):
        self.ws.close()


def test_a_loopback_client_receives_every_channel():
    view = FoxgloveView(port=_free_port())
    try:
        client = Client(view.port)
        assert client.pump(lambda: set(client.topics.values()) >= set(TOPICS), 10.0), client.topics
        T = np.eye(4)
        T[:3, 3] = (1.0, 2.0, 3.0)
        image = np.zeros((24, 32, 3), np.uint8)
        for n in range(20):  # (until the subscriptions are in place)
            view.frame(n * 100_000_000, image, T, "camera")
            view.keyframes(n * 100_000_000, [(0, np.eye(4)), (n, T)], np.ones((3, 4), np.float32), "camera")
            if client.pump(lambda: all(client.counts.get(t) for t in TOPICS), 0.3):
                break
        assert all(client.counts.get(t) for t in TOPICS), client.counts
        client.close()
    finally:
        view.close()


def test_it_listens_on_loopback_unless_told_otherwise():
    from sginit_ros.config import SginitConfig

    assert SginitConfig().foxglove.host == "127.0.0.1" and not SginitConfig().foxglove.enabled
    view = FoxgloveView(port=_free_port())
    try:
        addresses = [a for a in _listening(view.port)]
        assert addresses and all(a.startswith("127.") for a in addresses), addresses
    finally:
        view.close()


def _listening(port: int) -> list[str]:
    """IPv4 addresses with a TCP socket listening on port (/proc/net/tcp, state 0A)."""
    out = []
    for line in open("/proc/net/tcp").read().splitlines()[1:]:
        local, state = line.split()[1], line.split()[3]
        ip_hex, port_hex = local.split(":")
        if state == "0A" and int(port_hex, 16) == port:
            out.append(socket.inet_ntoa(struct.pack("<I", int(ip_hex, 16))))
    return out


@pytest.mark.ros
def test_vo_node_serves_the_view_while_it_replays(venv_bin, tmp_path):
    from sginit_ros.data.bag_writer import write_frames_to_bag
    from sginit_ros.data.synthetic import SyntheticSource

    bag = tmp_path / "bag"
    write_frames_to_bag(SyntheticSource("urban", frames=30, seed=8, size=(96, 320)), bag)
    port = _free_port()
    node = subprocess.Popen([str(venv_bin / "vo_node"), "--ros-args", "-p", f"replay_bag:={bag}", "-p",
                             "replay_rate:=1.0", "-p", "frontend.image_height:=96", "-p", "frontend.image_width:=320",
                             "-p", "frontend.warmup_keyframes:=3", "-p", "foxglove.enabled:=true",
                             "-p", f"foxglove.port:={port}", "-p", f"output.trajectory_dir:={tmp_path / 'traj'}"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        client = Client(port)
        assert client.pump(lambda: all(client.counts.get(t) for t in TOPICS), 40.0), (client.topics, client.counts)
        client.close()
    finally:
        node.terminate()
        out, _ = node.communicate(timeout=30)
    assert f"Foxglove view on ws://127.0.0.1:{port}" in out
