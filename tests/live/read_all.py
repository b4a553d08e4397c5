#!/usr/bin/env python3
"""A Foxglove WebSocket client with no dependencies, for measurements: connects to a live view
(supervisor run --live), subscribes to every advertised channel and reads until the server
closes, or, with --stall, subscribes and then never reads. Prints the messages per topic.

    python3 tests/live/read_all.py ws://127.0.0.1:8765 [--subprotocol foxglove.sdk.v1] [--stall]
"""
import argparse, base64, json, os, socket, struct, sys, time

def send_text(sock, text):
    data = text.encode()
    mask = os.urandom(4)
    head = bytes([0x81])
    n = len(data)
    if n < 126:
        head += bytes([0x80 | n])
    elif n < 65536:
        head += bytes([0x80 | 126]) + struct.pack(">H", n)
    else:
        head += bytes([0x80 | 127]) + struct.pack(">Q", n)
    sock.sendall(head + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(data)))

def read_exact(f, n):
    b = f.read(n)
    if b is None or len(b) < n:
        raise EOFError
    return b

def read_frame(f):
    h = read_exact(f, 2)
    n = h[1] & 0x7F
    if n == 126:
        n = struct.unpack(">H", read_exact(f, 2))[0]
    elif n == 127:
        n = struct.unpack(">Q", read_exact(f, 8))[0]
    return h[0] & 0x0F, read_exact(f, n)

def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("url")
    ap.add_argument("--subprotocol", default="foxglove.sdk.v1")
    ap.add_argument("--stall", action="store_true")
    ap.add_argument("--connect-timeout-s", type=float, default=15)
    a = ap.parse_args()
    host, port = a.url.removeprefix("ws://").rstrip("/").rsplit(":", 1)
    t0 = time.time()
    while True:
        try:
            sock = socket.create_connection((host, int(port)))
            break
        except OSError:
            if time.time() - t0 > a.connect_timeout_s:
                sys.exit(f"cannot connect to {a.url}")
            time.sleep(0.05)
    key = base64.b64encode(os.urandom(16)).decode()
    sock.sendall((f"GET / HTTP/1.1\r\nHost: {host}:{port}\r\nUpgrade: websocket\r\n"
                  f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n"
                  f"Sec-WebSocket-Protocol: {a.subprotocol}\r\n\r\n").encode())
    f = sock.makefile("rb")
    status = f.readline()
    if b" 101 " not in status:
        sys.exit(f"handshake refused: {status!r}")
    while f.readline() not in (b"\r\n", b""):
        pass
    topics, counts = {}, {}
    while not topics:
        op, payload = read_frame(f)
        if op == 1:
            m = json.loads(payload)
            if m.get("op") == "advertise":
                topics = {c["id"]: c["topic"] for c in m["channels"]}
    send_text(sock, json.dumps({"op": "subscribe",
                                "subscriptions": [{"id": i, "channelId": i} for i in topics]}))
    if a.stall:
        print(f"subscribed to {len(topics)} channels; not reading", flush=True)
        while sock.recv(1, socket.MSG_PEEK) is not None:
            time.sleep(3600)
    try:
        while True:
            op, payload = read_frame(f)
            if op == 2 and payload[:1] == b"\x01":
                t = topics[struct.unpack("<I", payload[1:5])[0]]
                counts[t] = counts.get(t, 0) + 1
            elif op == 8:
                break
    except (EOFError, ConnectionError):
        pass
    print(json.dumps({"subprotocol": a.subprotocol, "messages": counts}))

if __name__ == "__main__":
    main()
