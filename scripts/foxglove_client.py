#!/usr/bin/env python3
"""A Foxglove WebSocket client on the standard library alone, for measuring `trainer train
--live` with a viewer attached: it connects to ws://HOST:PORT (retrying until the server is up),
subscribes to every advertised channel, reads until the server closes the connection and prints
how many messages of each topic it received.

    scripts/foxglove_client.py 127.0.0.1:8765
"""

import base64
import json
import os
import socket
import struct
import sys
import time


def connect(host, port, timeout_s=600):
    start = time.time()
    while True:
        try:
            s = socket.create_connection((host, port))
            break
        except OSError:
            if time.time() - start > timeout_s:
                raise
            time.sleep(0.2)
    key = base64.b64encode(os.urandom(16)).decode()
    s.sendall(
        (
            f"GET / HTTP/1.1\r\nHost: {host}:{port}\r\nUpgrade: websocket\r\n"
            f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\n"
            "Sec-WebSocket-Version: 13\r\nSec-WebSocket-Protocol: foxglove.sdk.v1\r\n\r\n"
        ).encode()
    )
    head = b""
    while not head.endswith(b"\r\n\r\n"):
        head += s.recv(1)
    if not head.startswith(b"HTTP/1.1 101"):
        sys.exit(f"no WebSocket upgrade: {head!r}")
    return s


def read_exact(s, n):
    out = b""
    while len(out) < n:
        chunk = s.recv(n - len(out))
        if not chunk:
            raise EOFError
        out += chunk
    return out


def read_frame(s):
    b0, b1 = read_exact(s, 2)
    n = b1 & 0x7F
    if n == 126:
        (n,) = struct.unpack(">H", read_exact(s, 2))
    elif n == 127:
        (n,) = struct.unpack(">Q", read_exact(s, 8))
    return b0 & 0x0F, read_exact(s, n)


def send_text(s, text):
    data = text.encode()
    mask = os.urandom(4)
    head = bytes([0x81])
    if len(data) < 126:
        head += bytes([0x80 | len(data)])
    else:
        head += bytes([0x80 | 126]) + struct.pack(">H", len(data))
    s.sendall(head + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(data)))


def main():
    host, port = sys.argv[1].rsplit(":", 1)
    s = connect(host, int(port))
    topics = {}
    counts = {}
    try:
        while True:
            opcode, payload = read_frame(s)
            if opcode == 8:
                break
            if opcode == 1:
                msg = json.loads(payload)
                if msg.get("op") == "advertise":
                    subs = []
                    for c in msg["channels"]:
                        sub = len(topics) + 1
                        topics[sub] = c["topic"]
                        subs.append({"id": sub, "channelId": c["id"]})
                    send_text(s, json.dumps({"op": "subscribe", "subscriptions": subs}))
            elif opcode == 2 and payload[0] == 1:
                (sub,) = struct.unpack("<I", payload[1:5])
                counts[topics.get(sub, "?")] = counts.get(topics.get(sub, "?"), 0) + 1
    except (EOFError, ConnectionError):
        pass
    print(json.dumps(counts, sort_keys=True))


if __name__ == "__main__":
    main()
