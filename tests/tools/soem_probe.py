#!/usr/bin/env python3
"""A second EtherCAT master for the tests: SOEM (through pysoem) reads a bus and prints JSON.

Run as root (a raw socket), on the master's end of the bus, while no other master uses it:

    soem_probe.py IFACE [--sdo IDX:SUB[:SIZE]]... [--sdo-ca IDX[:SUB]]...
                        [--write IDX:SUB:HEX]... [--od] [--od-values]
                        [--request STATE [--ack]] [--op CYCLES [--set IDX:SUB=VALUE]... [--dc NS]]
                        [--al-before]

What it does, in this order:
- `--al-before`: each slave's AL state, error flag and AL status code as found, before SOEM
  touches the bus (its `config_init` resets every slave to INIT): what a run left, read with
  raw frames of this script's own (a BRD counting the slaves, then an APRD of 0x0130 each);
- `config_init` (SOEM's discovery: the SII identity, the mailboxes; every slave to PRE-OP), and
  for each slave its name, vendor id, product code, revision (from the SII), AL state, the
  error flag and the AL status code;
- `--write`: SDO downloads of the bytes HEX (little endian, as on the wire), in order; then
  `--sdo`: SDO uploads (SIZE bytes of buffer; 0 or none: SOEM's 256) and `--sdo-ca`: complete
  access uploads (so they read what the writes left); each result is `{"ok": true, "len", "hex"}` or `{"ok": false, "error": "sdo-abort",
  "abort_code", "text"}` (or `"packet"` / `"mailbox"` / `"wkc"` errors, with SOEM's code);
- `--od`: the object dictionary through SDO information (every object's index, name, object
  code, data type, and each entry's data type, bit length and access); `--od-values`: with
  it, every entry read with a buffer of exactly its own size (bit length rounded up to bytes);
- `--request STATE` (init, preop, safeop, op): that state requested of every slave as it is
  (no mapping), then the AL states and codes read back (a refused transition shows the error
  flag and the code); `--ack`: then the error acknowledged (PRE-OP with the ack bit);
- `--op CYCLES`: `config_map` (SOEM reads the PDO mapping by SDO, complete access when the SII
  claims it, and programs the SyncManagers and FMMUs), `config_dc` (and SYNC0 every NS ns with
  `--dc`), SAFE-OP, OP, then CYCLES process data exchanges 1 ms apart. `--set IDX:SUB=VALUE`
  puts VALUE in every slave's outputs where the object is mapped. Reported: the IO map size,
  the states reached, the expected and last working counter, and per slave the mapped
  objects of its outputs and inputs (offset, bits, value of the last exchange). The
  exchanges' working counters: `wkc_good` (the expected one), `wkc_timeouts` (no reply
  within SOEM's 2 ms: EC_NOFRAME) and `wkc_wrong` (each reply with another count).

The JSON object goes to stdout; exit 0 when the bus answered (whatever the slaves said), 1 when
no slave was found or the interface could not be opened, 2 for bad arguments.
"""

import argparse
import json
import socket
import struct
import sys
import time

import pysoem

STATES = {
    "init": pysoem.INIT_STATE,
    "preop": pysoem.PREOP_STATE,
    "safeop": pysoem.SAFEOP_STATE,
    "op": pysoem.OP_STATE,
}
STATE_NAMES = {1: "INIT", 2: "PRE-OP", 3: "BOOT", 4: "SAFE-OP", 8: "OP"}


def number(text):
    return int(text, 0)


def parse_object(text):
    """IDX:SUB -> (index, sub)."""
    idx, sub = text.split(":")[:2]
    return number(idx), number(sub)


def hx(value, width=4):
    return f"0x{value:0{width}x}"


# The source address of this script's own frames (the replies to other masters' frames on
# the same link are not ours).
SOURCE_MAC = b"\x00\x24\x50\x52\x4f\x42"


def frame(datagrams):
    """An EtherCAT frame (broadcast, this script's source address) of `datagrams`, each
    (command, address u32, length, data)."""
    body = b""
    for k, (cmd, addr, length, data) in enumerate(datagrams):
        more = 0x8000 if k + 1 < len(datagrams) else 0
        body += struct.pack("<BBIHH", cmd, k, addr, length | more, 0)
        body += data.ljust(length, b"\0") + b"\0\0"
    eth = b"\xff" * 6 + SOURCE_MAC + struct.pack(">H", 0x88A4)
    out = eth + struct.pack("<H", len(body) | 0x1000) + body
    return out.ljust(60, b"\0")


def datagrams_of(reply):
    """The datagrams of a reply frame: (data, working counter) each."""
    out, at = [], 16
    end = 16 + (struct.unpack_from("<H", reply, 14)[0] & 0x07FF)
    while at + 12 <= end:
        length = struct.unpack_from("<H", reply, at + 6)[0]
        n = length & 0x07FF
        data = reply[at + 10 : at + 10 + n]
        wkc = struct.unpack_from("<H", reply, at + 10 + n)[0]
        out.append((data, wkc))
        at += 12 + n
        if not length & 0x8000:
            break
    return out


def exchange(sock, datagrams, timeout_s=0.5):
    """Sends a frame, returns its reply's datagrams (the frame back with the U/L bit of its
    source address set, as an ESC's port 0 sends it)."""
    sock.send(frame(datagrams))
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        sock.settimeout(max(deadline - time.monotonic(), 0.001))
        try:
            reply = sock.recv(2048)
        except socket.timeout:
            break
        # Ours: this script's source address, with the U/L bit an ESC's port 0 sets.
        ours = reply[7:12] == SOURCE_MAC[1:] and reply[6] & ~0x02 == SOURCE_MAC[0]
        if len(reply) > 16 and reply[12:14] == b"\x88\xa4" and reply[6] & 0x02 and ours:
            got = datagrams_of(reply)
            # The reply to this frame, not a late one to an earlier frame (the same source
            # address): as many datagrams, each of the length asked for.
            if [len(d) for d, _ in got] == [length for _, _, length, _ in datagrams]:
                return got
    return None


def al_as_found(interface):
    """Every slave's AL status and code as found (before SOEM's config_init resets them)."""
    sock = socket.socket(socket.AF_PACKET, socket.SOCK_RAW, socket.htons(0x88A4))
    try:
        sock.bind((interface, 0))
        counted = exchange(sock, [(7, 0, 2, b"")])  # BRD of the ESC type: wkc = slaves
        if not counted:
            return {"error": "no answer to a broadcast read"}
        n = counted[0][1]
        # APRD of AL status, reserved, AL status code (0x0130..0x0135) at positions 0, -1 ...
        reads = [(1, ((-k) & 0xFFFF) | (0x0130 << 16), 6, b"") for k in range(n)]
        got = exchange(sock, reads)
        if not got:
            return {"error": "no answer to the AL status reads"}
        slaves = []
        for k, (data, wkc) in enumerate(got):
            status, _, code = struct.unpack("<HHH", data)
            slaves.append(
                {
                    "position": k,
                    "answered": wkc == 1,
                    "al_state": status & 0x0F,
                    "al_state_name": STATE_NAMES.get(status & 0x0F, f"unknown {status & 0x0F}"),
                    "al_error": bool(status & 0x10),
                    "al_status_code": code,
                }
            )
        return {"slaves": slaves}
    finally:
        sock.close()


def outcome(call):
    """The result of one SDO transfer, as JSON."""
    try:
        data = call()
    except pysoem.SdoError as e:
        return {"ok": False, "error": "sdo-abort", "abort_code": e.abort_code, "text": e.desc}
    except pysoem.PacketError as e:
        return {"ok": False, "error": "packet", "code": e.error_code, "text": str(e)}
    except pysoem.MailboxError as e:
        return {"ok": False, "error": "mailbox", "code": e.error_code, "text": e.desc}
    except pysoem.WkcError as e:
        return {"ok": False, "error": "wkc", "wkc": e.wkc, "text": str(e)}
    if data is None:
        return {"ok": True}
    return {"ok": True, "len": len(data), "hex": bytes(data).hex()}


def al_of(slave):
    state = slave.state
    return {
        "al_state": state & 0x0F,
        "al_state_name": STATE_NAMES.get(state & 0x0F, f"unknown {state & 0x0F}"),
        "al_error": bool(state & pysoem.STATE_ERROR),
        "al_status_code": slave.al_status,
        "al_status_text": pysoem.al_status_code_to_string(slave.al_status),
    }


def read_od(slave, with_values):
    """The dictionary through SDO information; with_values: every entry read at its size."""
    objects = []
    for obj in slave.od:
        entries = []
        subs = obj.entries or [None]
        for sub, entry in enumerate(subs):
            e = entry if entry is not None else obj
            item = {
                "subindex": sub,
                "name": e.name.decode("utf8", "replace") if isinstance(e.name, bytes) else e.name,
                "data_type": e.data_type,
                "bit_length": e.bit_length,
                "access": e.obj_access,
            }
            if with_values and e.bit_length > 0:
                size = (e.bit_length + 7) // 8
                item["read"] = outcome(
                    lambda i=obj.index, s=sub, n=size: slave.sdo_read(i, s, n)
                )
            entries.append(item)
        name = obj.name.decode("utf8", "replace") if isinstance(obj.name, bytes) else obj.name
        objects.append(
            {
                "index": obj.index,
                "name": name,
                "object_code": obj.object_code,
                "data_type": obj.data_type,
                "entries": entries,
            }
        )
    return objects


def pdo_layout(slave, assign):
    """The objects an SM's assignment maps (0x1C12 outputs, 0x1C13 inputs), by SDO: a list of
    (index, sub, bit offset, bits)."""
    layout, bit = [], 0
    count = slave.sdo_read(assign, 0, 1)[0]
    for k in range(1, count + 1):
        pdo = int.from_bytes(slave.sdo_read(assign, k, 2), "little")
        for m in range(1, slave.sdo_read(pdo, 0, 1)[0] + 1):
            entry = int.from_bytes(slave.sdo_read(pdo, m, 4), "little")
            idx, sub, bits = entry >> 16, (entry >> 8) & 0xFF, entry & 0xFF
            layout.append((idx, sub, bit, bits))
            bit += bits
    return layout


def decode(layout, image):
    out = {}
    for idx, sub, bit, bits in layout:
        if idx == 0:
            continue  # padding
        raw = image[bit // 8 : (bit + bits + 7) // 8]
        out[f"{hx(idx)}:{sub}"] = {
            "offset_bits": bit,
            "bits": bits,
            "hex": bytes(raw).hex(),
            "value": int.from_bytes(raw, "little"),
        }
    return out


def go_op(master, args, report):
    """config_map, config_dc, SAFE-OP, OP, process data."""
    op = {}
    report["op"] = op
    layouts = []
    for s in master.slaves:
        try:
            layouts.append((pdo_layout(s, 0x1C12), pdo_layout(s, 0x1C13)))
        except (pysoem.SdoError, pysoem.PacketError, pysoem.MailboxError, pysoem.WkcError) as e:
            op.setdefault("layout_errors", []).append(str(e))
            layouts.append(([], []))
    try:
        op["io_map_bytes"] = master.config_map()
    except pysoem.ConfigMapError as e:
        op["config_map_error"] = [str(x) for x in e.error_list]
        return
    op["dc_slaves"] = bool(master.config_dc())
    if args.dc:
        for s in master.slaves:
            s.dc_sync(True, args.dc)
    op["safeop"] = STATE_NAMES.get(master.state_check(pysoem.SAFEOP_STATE, 1_000_000), "?")
    sets = []
    for text in args.set:
        obj, value = text.split("=")
        sets.append((parse_object(obj), number(value)))
    for s, (outs, _) in zip(master.slaves, layouts):
        image = bytearray(s.output)
        for (idx, sub), value in sets:
            for i, b, bit, bits in outs:
                if (i, b) == (idx, sub):
                    n = (bits + 7) // 8
                    image[bit // 8 : bit // 8 + n] = (value & ((1 << bits) - 1)).to_bytes(n, "little")
        s.output = bytes(image)
    master.send_processdata()
    master.receive_processdata(2000)
    master.state = pysoem.OP_STATE
    master.write_state()
    reached = False
    for _ in range(1000):
        master.send_processdata()
        master.receive_processdata(2000)
        if master.state_check(pysoem.OP_STATE, 1000) == pysoem.OP_STATE:
            reached = True
            break
        time.sleep(0.001)
    op["op_reached"] = reached
    op["expected_wkc"] = master.expected_wkc
    wkcs = []
    for _ in range(args.op):
        master.send_processdata()
        wkcs.append(master.receive_processdata(2000))
        time.sleep(0.001)
    # A frame not back within the 2 ms SOEM waits (EC_NOFRAME, -1: a stall of this host, or
    # of the emulator, a process of it) is a timeout, not a wrong working counter: a reply
    # that came back with another count than expected is what a drive's error looks like.
    op["wkc_last"] = wkcs[-1] if wkcs else None
    op["wkc_good"] = sum(1 for w in wkcs if w == master.expected_wkc)
    op["wkc_timeouts"] = sum(1 for w in wkcs if w < 0)
    op["wkc_wrong"] = [w for w in wkcs if w >= 0 and w != master.expected_wkc]
    op["wkc_all_expected"] = all(w == master.expected_wkc for w in wkcs)
    master.read_state()
    op["slaves"] = []
    for pos, (s, (outs, ins)) in enumerate(zip(master.slaves, layouts)):
        report["slaves"][pos].update(al_of(s))
        op["slaves"].append(
            {
                "outputs": decode(outs, s.output),
                "inputs": decode(ins, s.input),
                "output_bytes": len(s.output),
                "input_bytes": len(s.input),
            }
        )


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("interface")
    p.add_argument("--sdo", action="append", default=[], metavar="IDX:SUB[:SIZE]")
    p.add_argument("--sdo-ca", action="append", default=[], metavar="IDX[:SUB]")
    p.add_argument("--write", action="append", default=[], metavar="IDX:SUB:HEX")
    p.add_argument("--od", action="store_true")
    p.add_argument("--od-values", action="store_true")
    p.add_argument("--request", choices=sorted(STATES))
    p.add_argument("--ack", action="store_true")
    p.add_argument("--op", type=int, metavar="CYCLES")
    p.add_argument("--set", action="append", default=[], metavar="IDX:SUB=VALUE")
    p.add_argument("--dc", type=int, metavar="NS")
    p.add_argument("--al-before", action="store_true")
    args = p.parse_args()
    found = al_as_found(args.interface) if args.al_before else None

    master = pysoem.Master()
    try:
        master.open(args.interface)
    except (ConnectionError, OSError) as e:
        print(json.dumps({"interface": args.interface, "error": f"open: {e}"}))
        return 1
    report = {"interface": args.interface, "pysoem": pysoem.__version__, "slaves": []}
    if found is not None:
        report["al_before"] = found
    try:
        found = master.config_init()
        report["slaves_found"] = max(found, 0)
        if found <= 0:
            print(json.dumps(report))
            return 1
        master.state_check(pysoem.PREOP_STATE, 1_000_000)
        master.read_state()
        for pos, s in enumerate(master.slaves):
            item = {
                "position": pos,
                "name": s.name,
                "vendor_id": s.man,
                "product_code": s.id,
                "revision": s.rev,
            }
            item.update(al_of(s))
            writes = []
            for text in args.write:
                idx, sub, data = text.split(":")
                r = outcome(lambda: s.sdo_write(number(idx), number(sub), bytes.fromhex(data)))
                r.update({"index": number(idx), "subindex": number(sub), "data": data})
                writes.append(r)
            item["writes"] = writes
            sdo = []
            for text in args.sdo:
                parts = text.split(":")
                idx, sub = number(parts[0]), number(parts[1])
                size = number(parts[2]) if len(parts) > 2 else 0
                r = outcome(lambda: s.sdo_read(idx, sub, size))
                r.update({"index": idx, "subindex": sub, "size": size})
                sdo.append(r)
            item["sdo"] = sdo
            ca = []
            for text in args.sdo_ca:
                parts = text.split(":")
                idx = number(parts[0])
                sub = number(parts[1]) if len(parts) > 1 else 0
                r = outcome(lambda: s.sdo_read(idx, sub, 0, True))
                r.update({"index": idx, "subindex": sub})
                ca.append(r)
            item["sdo_ca"] = ca
            if args.od or args.od_values:
                try:
                    item["od"] = read_od(s, args.od_values)
                except pysoem.SdoInfoError as e:
                    item["od_error"] = str(e)
            report["slaves"].append(item)
        if args.request:
            for s in master.slaves:
                s.state = STATES[args.request]
                s.write_state()
            time.sleep(0.05)
            master.read_state()
            report["request"] = {"state": args.request, "slaves": [al_of(s) for s in master.slaves]}
            if args.ack:
                for s in master.slaves:
                    s.state = pysoem.PREOP_STATE | pysoem.STATE_ACK
                    s.write_state()
                time.sleep(0.05)
                master.read_state()
                report["ack"] = {"slaves": [al_of(s) for s in master.slaves]}
        if args.op is not None:
            go_op(master, args, report)
    finally:
        master.close()
    print(json.dumps(report))
    return 0


if __name__ == "__main__":
    sys.exit(main())
