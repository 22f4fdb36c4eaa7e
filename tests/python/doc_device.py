#!/usr/bin/env python3
"""A motor-controller device of the X-drive serial link, written from docs/serial-link.md only.

This is the "third party" check of the document: everything here follows the document's
sections (named in the comments), not the Rust crate. Python 3 standard library only.

The device drives four simulated wheels: each wheel's encoder integrates the power applied
to it (full power turns it one revolution per second), so the counts move the way the host
commands them.

Modes:
  doc_device.py [--stdio]           frames on stdin, frames on stdout (binary); exits on EOF
  doc_device.py --pty               serves on a new pseudo-terminal; the first stdout line is
                                    "pty: /dev/pts/N" (e.g. for `fleet robot --hardware
                                    serial:/dev/pts/N`); runs until killed
  doc_device.py --fd N              frames on file descriptor N, both ways
  doc_device.py --self-test DOC     checks this file's framing against DOC's test vectors

While it runs, SIGUSR1 toggles the e-stop input ("E-stop input and faults").
"""

import argparse
import os
import re
import select
import signal
import struct
import sys
import time
import zlib

# --- "Messages" / "Field encoding": the message types and their exact lengths ------------
# Little-endian, packed ("<"), type byte first.
HOST_HELLO = 0x00  # host -> device, 24 bytes
POWERS = 0x01  # host -> device, 13 bytes
DEVICE_HELLO = 0x00  # device -> host, 39 bytes
SAMPLE = 0x01  # device -> host, 34 bytes

HOST_HELLO_FMT = "<BH16sBI"  # type, protocol_version, host_name, wheel_count, counts_per_rev
POWERS_FMT = "<BI4h"  # type, seq, power[0..4]
DEVICE_HELLO_FMT = "<BH16sBIHIIIB"  # type, version, name, wheels, cpr, power_max, period, caps,
#                                     boot_id, result
SAMPLE_FMT = "<BI4iIBHHHH"  # type, time_us, counts[4], applied_seq, state, fault, mV, bad, trips
assert struct.calcsize(HOST_HELLO_FMT) == 24
assert struct.calcsize(POWERS_FMT) == 13
assert struct.calcsize(DEVICE_HELLO_FMT) == 39
assert struct.calcsize(SAMPLE_FMT) == 34

PROTOCOL_VERSION = 1  # "Versioning"
WHEEL_COUNT = 4

# "State bits"
ARMED = 0x01
WATCHDOG_TRIPPED = 0x02
ESTOP_INPUT = 0x04
FAULT = 0x08

# "Capability bits"
CAP_SUPPLY_VOLTAGE = 0x1
CAP_ESTOP_INPUT = 0x2
CAP_FAULT_CODES = 0x4

# "Hello result codes"
ACCEPTED = 0
VERSION_MISMATCH = 1
WHEEL_COUNT_MISMATCH = 2
COUNTS_PER_REV_MISMATCH = 3

WATCHDOG_US = 100_000  # "Watchdog": more than 100 ms without a valid frame
MAX_FRAME = 64  # "Frame lengths and resynchronization"


# --- "Frame check (CRC-32)": CRC-32/ISO-HDLC, appended little-endian -------------------------
def crc32(data: bytes) -> int:
    return zlib.crc32(data) & 0xFFFFFFFF


# --- "Framing" / "COBS" ------------------------------------------------------------------
def cobs_encode(payload: bytes) -> bytes:
    out = bytearray([0])
    code_at = 0
    for b in payload:
        if b == 0:
            out[code_at] = len(out) - code_at
            code_at = len(out)
            out.append(0)
        else:
            out.append(b)
    out[code_at] = len(out) - code_at
    return bytes(out)


def cobs_decode(f: bytes):
    out = bytearray()
    i = 0
    while i < len(f):
        code = f[i]
        if code == 0 or i + code > len(f):
            return None  # the group runs past the end: reject the frame
        out += f[i + 1 : i + code]
        i += code
        if i < len(f) and code != 0xFF:
            out.append(0)
    return bytes(out)


def encode_frame(message: bytes) -> bytes:
    """frame = COBS(message || CRC-32(message) little-endian) || 0x00"""
    return cobs_encode(message + struct.pack("<I", crc32(message))) + b"\x00"


class FrameError(Exception):
    """Why a frame was dropped: "cobs", "crc", "type" or "length"."""


def decode_frame(body: bytes, lengths: dict) -> bytes:
    """Checks one frame (the bytes before its sentinel) and returns its message bytes.

    `lengths` maps each type of this direction to its exact length ("Field encoding")."""
    data = cobs_decode(body)
    if data is None:
        raise FrameError("cobs")
    if len(data) < 5:
        raise FrameError("crc")
    message, check = data[:-4], data[-4:]
    if struct.pack("<I", crc32(message)) != check:
        raise FrameError("crc")
    if message[0] not in lengths:
        raise FrameError("type")
    if len(message) != lengths[message[0]]:
        raise FrameError("length")
    return message


class Receiver:
    """Collects bytes up to each 0x00; drops frames over 64 bytes (sentinel included)."""

    def __init__(self, lengths):
        self.lengths = lengths
        self.buf = bytearray()
        self.overflow = False

    def push(self, data: bytes):
        """Yields ("ok", message) or ("bad", reason) for each frame that ends in `data`."""
        for b in data:
            if b != 0:
                if len(self.buf) < MAX_FRAME:
                    self.buf.append(b)
                else:
                    self.overflow = True
                continue
            body, overflow = bytes(self.buf), self.overflow
            self.buf.clear()
            self.overflow = False
            if overflow:
                yield ("bad", "too long")
            elif body:  # an empty frame (two zeros) is skipped
                try:
                    yield ("ok", decode_frame(body, self.lengths))
                except FrameError as e:
                    yield ("bad", str(e))


def pack_name(name: str) -> bytes:
    """A name: 16 bytes of UTF-8, zero-padded ("Field encoding")."""
    raw = name.encode("utf-8")[:16]
    return raw + b"\x00" * (16 - len(raw))


def wrap_i32(value: int) -> int:
    """32-bit two's-complement wrap ("Counts and clock")."""
    return (value + 2**31) % 2**32 - 2**31


# --- The device: "Session", "Timing", "Counts and clock" -----------------------------------
class Device:
    def __init__(self, args, write):
        self.write = write
        self.name = args.name
        self.counts_per_rev = args.counts_per_rev
        self.power_max = args.power_max
        self.sample_period_us = args.sample_period_us
        self.capabilities = CAP_ESTOP_INPUT
        # "boot_id": a random number, not 0, chosen at power-up.
        self.boot_id = args.boot_id if args.boot_id is not None else struct.unpack("<I", os.urandom(4))[0] | 1
        self.receiver = Receiver({HOST_HELLO: 24, POWERS: 13})
        self.t0 = time.monotonic_ns() // 1000
        self.clock_start = args.clock_start_us
        self.verbose = args.verbose
        # Session state
        self.session = False
        self.armed = False
        self.tripped = False
        self.applied_seq = None  # None: nothing applied this session (reported as 0)
        self.last_valid_rx = self.now_us()
        self.last_sample = self.now_us()
        # Counters
        self.bad_frames = 0
        self.watchdog_trips = 0
        # Hardware model
        self.powers = [0, 0, 0, 0]
        self.position = [float(args.counts_start)] * 4
        self.last_model_us = time.monotonic_ns() // 1000
        self.estop = False
        self.fault_code = 0

    def log(self, text):
        if self.verbose:
            print(f"doc_device: {text}", file=sys.stderr, flush=True)

    def now_us(self) -> int:
        """The device clock: microseconds, wrapping u32 ("Counts and clock")."""
        return (time.monotonic_ns() // 1000 - self.t0 + self.clock_start) & 0xFFFFFFFF

    def elapsed(self, since: int) -> int:
        return (self.now_us() - since) & 0xFFFFFFFF

    def set_powers(self, powers):
        self.model()
        self.powers = list(powers)

    def model(self):
        """The encoders integrate the powers: full power is one revolution per second."""
        now = time.monotonic_ns() // 1000
        dt = (now - self.last_model_us) / 1e6
        self.last_model_us = now
        for w in range(4):
            self.position[w] += self.powers[w] / self.power_max * self.counts_per_rev * dt

    def counts(self):
        self.model()
        return [wrap_i32(int(p)) for p in self.position]

    def held(self) -> bool:
        """"E-stop input and faults": motors held at zero."""
        return self.estop or self.fault_code != 0

    # "Handshake", step 2 and 3
    def on_hello(self, message: bytes):
        _, version, _host_name, wheels, cpr = struct.unpack(HOST_HELLO_FMT, message)
        if version != PROTOCOL_VERSION:
            result = VERSION_MISMATCH
        elif wheels != WHEEL_COUNT:
            result = WHEEL_COUNT_MISMATCH
        elif cpr != self.counts_per_rev:
            result = COUNTS_PER_REV_MISMATCH
        else:
            result = ACCEPTED
        # On every hello: motors to zero, forget applied_seq, clear WATCHDOG_TRIPPED.
        self.set_powers([0, 0, 0, 0])
        self.applied_seq = None
        self.tripped = False
        self.session = self.armed = result == ACCEPTED
        self.send(
            struct.pack(
                DEVICE_HELLO_FMT,
                DEVICE_HELLO,
                PROTOCOL_VERSION,
                pack_name(self.name),
                WHEEL_COUNT,
                self.counts_per_rev,
                self.power_max,
                self.sample_period_us,
                self.capabilities,
                self.boot_id,
                result,
            )
        )
        self.log(f"hello: result {result}")
        if result == ACCEPTED:
            # The first sample follows the hello at once.
            self.send_sample()

    # "Sequence numbers"
    def on_powers(self, message: bytes):
        _, seq, *powers = struct.unpack(POWERS_FMT, message)
        if not self.armed:
            return
        if self.applied_seq is not None:
            diff = (seq - self.applied_seq) & 0xFFFFFFFF
            if diff == 0 or diff >= 2**31:  # not newer: a duplicate or a late frame
                return
        self.applied_seq = seq
        clamped = [max(-self.power_max, min(self.power_max, p)) for p in powers]
        self.set_powers([0, 0, 0, 0] if self.held() else clamped)

    def send_sample(self):
        self.last_sample = self.now_us()
        state = 0
        if self.armed:
            state |= ARMED
        if self.tripped:
            state |= WATCHDOG_TRIPPED
        if self.estop:
            state |= ESTOP_INPUT
        if self.fault_code:
            state |= FAULT
        self.send(
            struct.pack(
                SAMPLE_FMT,
                SAMPLE,
                self.last_sample,
                *self.counts(),
                self.applied_seq or 0,
                state,
                self.fault_code,
                0,  # supply_mv: not measured
                self.bad_frames & 0xFFFF,
                self.watchdog_trips & 0xFFFF,
            )
        )

    def send(self, message: bytes):
        self.write(encode_frame(message))

    def receive(self, data: bytes):
        for verdict, value in self.receiver.push(data):
            if verdict == "bad":
                self.bad_frames += 1
                self.log(f"dropped a frame: {value}")
                continue
            self.last_valid_rx = self.now_us()  # any valid frame feeds the watchdog
            if value[0] == HOST_HELLO:
                self.on_hello(value)
            else:
                self.on_powers(value)

    def tick(self):
        # "Watchdog", device side
        if self.armed and self.elapsed(self.last_valid_rx) > WATCHDOG_US:
            self.armed = False
            self.tripped = True
            self.watchdog_trips += 1
            self.set_powers([0, 0, 0, 0])
            self.log("watchdog tripped")
        if self.held():
            self.set_powers([0, 0, 0, 0])
        # "Timing": a sample every sample_period_us while a session is open, tripped or not.
        if self.session and self.elapsed(self.last_sample) >= self.sample_period_us:
            self.send_sample()


def write_all(fd, drop_when_full):
    def write(data: bytes):
        while data:
            try:
                n = os.write(fd, data)
            except BlockingIOError:
                if drop_when_full:
                    return  # nobody is reading: the link may drop bytes
                select.select([], [fd], [], 0.1)
                continue
            data = data[n:]

    return write


def serve(args, fd_in, fd_out, drop_when_full=False):
    device = Device(args, write_all(fd_out, drop_when_full))

    def toggle_estop(_signum, _frame):
        device.estop = not device.estop
        device.log(f"e-stop input {'on' if device.estop else 'off'}")

    signal.signal(signal.SIGUSR1, toggle_estop)
    deadline = time.monotonic() + args.duration if args.duration else None
    while deadline is None or time.monotonic() < deadline:
        readable, _, _ = select.select([fd_in], [], [], 0.001)
        if readable:
            try:
                data = os.read(fd_in, 4096)
            except BlockingIOError:
                data = b""
            except OSError:
                return  # the other end is gone
            if not data and not args.pty:
                return  # EOF on stdin / the fd
            device.receive(data)
        device.tick()


def serve_pty(args):
    import tty

    master, slave = os.openpty()
    # Raw bytes both ways: no echo, no line editing, no CR/LF translation.
    tty.setraw(slave)
    os.set_blocking(master, False)
    print(f"pty: {os.ttyname(slave)}", flush=True)
    # The slave stays open here, so that the master reads no EOF while no host has it open.
    serve(args, master, master, drop_when_full=True)


# --- Self-test against the document's "Test vectors" -----------------------------------
def parse_vectors(doc: str):
    vectors = []
    for block in re.findall(r"```[a-z]*\n(vector:.*?)```", doc, re.S):
        fields = {}
        for line in block.strip().splitlines():
            key, _, value = line.partition(":")
            fields[key.strip()] = value.strip()
        vectors.append(fields)
    return vectors


def hexbytes(text: str) -> bytes:
    return bytes(int(b, 16) for b in text.split())


def ints(text: str):
    return [int(v) for v in text.strip("[]").split(",")]


def num(text: str) -> int:
    return int(text.split()[0], 0)


def build(v) -> tuple:
    kind = v["message"]
    if kind == "HostHello":
        m = struct.pack(
            HOST_HELLO_FMT,
            HOST_HELLO,
            num(v["protocol_version"]),
            pack_name(v["host_name"].strip('"')),
            num(v["wheel_count"]),
            num(v["counts_per_rev"]),
        )
        return m, {HOST_HELLO: 24, POWERS: 13}
    if kind == "Powers":
        m = struct.pack(POWERS_FMT, POWERS, num(v["seq"]), *ints(v["powers"]))
        return m, {HOST_HELLO: 24, POWERS: 13}
    if kind == "DeviceHello":
        m = struct.pack(
            DEVICE_HELLO_FMT,
            DEVICE_HELLO,
            num(v["protocol_version"]),
            pack_name(v["firmware_name"].strip('"')),
            num(v["wheel_count"]),
            num(v["counts_per_rev"]),
            num(v["power_max"]),
            num(v["sample_period_us"]),
            num(v["capabilities"]),
            num(v["boot_id"]),
            num(v["result"]),
        )
        return m, {DEVICE_HELLO: 39, SAMPLE: 34}
    if kind == "Sample":
        m = struct.pack(
            SAMPLE_FMT,
            SAMPLE,
            num(v["time_us"]),
            *ints(v["counts"]),
            num(v["applied_seq"]),
            num(v["state"]),
            num(v["fault_code"]),
            num(v["supply_mv"]),
            num(v["bad_frames"]),
            num(v["watchdog_trips"]),
        )
        return m, {DEVICE_HELLO: 39, SAMPLE: 34}
    raise ValueError(f"unknown message {kind}")


def self_test(path: str) -> int:
    doc = open(path, encoding="utf-8").read()
    assert crc32(b"123456789") == 0xCBF43926
    vectors = parse_vectors(doc)
    assert len(vectors) >= 7, f"only {len(vectors)} vectors"
    for v in vectors:
        name = v["vector"]
        if v["message"] == "corrupt":
            receiver = Receiver({HOST_HELLO: 24, POWERS: 13, DEVICE_HELLO: 39, SAMPLE: 34})
            got = list(receiver.push(hexbytes(v["frame"])))
            assert got == [("bad", "crc")], f"{name}: {got}"
            continue
        message, lengths = build(v)
        assert message.hex(" ") == v["payload"], f"{name}: payload {message.hex(' ')}"
        assert crc32(message) == num(v["crc"]), f"{name}: crc"
        assert struct.pack("<I", crc32(message)).hex(" ") == v["crc_bytes"], f"{name}: crc_bytes"
        frame = encode_frame(message)
        assert frame.hex(" ") == v["frame"], f"{name}: frame {frame.hex(' ')}"
        got = list(Receiver(lengths).push(frame))
        assert got == [("ok", message)], f"{name}: decoded {got}"
    print(f"doc_device: {len(vectors)} vectors of {path} check", file=sys.stderr)
    return 0


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--stdio", action="store_true", help="frames on stdin/stdout (default)")
    mode.add_argument("--pty", action="store_true", help="serve on a new pseudo-terminal")
    mode.add_argument("--fd", type=int, help="frames on this file descriptor")
    mode.add_argument("--self-test", metavar="DOC", help="check the framing against DOC's vectors")
    p.add_argument("--name", default="doc_device.py 1", help="firmware_name (16 bytes at most)")
    p.add_argument("--counts-per-rev", type=int, default=900)
    p.add_argument("--power-max", type=int, default=127)
    p.add_argument("--sample-period-us", type=int, default=10_000)
    p.add_argument("--boot-id", type=lambda t: int(t, 0), help="boot_id (default: random, not 0)")
    p.add_argument("--clock-start-us", type=int, default=0, help="the clock's first value (test its wrap)")
    p.add_argument("--counts-start", type=int, default=0, help="the counts' first value (test their wrap)")
    p.add_argument("--duration", type=float, default=0, help="exit after this many seconds (0: never)")
    p.add_argument("--verbose", action="store_true", help="log events on stderr")
    args = p.parse_args()
    if args.self_test:
        return self_test(args.self_test)
    if args.pty:
        serve_pty(args)
    elif args.fd is not None:
        serve(args, args.fd, args.fd)
    else:
        serve(args, sys.stdin.fileno(), sys.stdout.fileno())
    return 0


if __name__ == "__main__":
    try:
        sys.exit(main())
    except KeyboardInterrupt:
        sys.exit(0)
