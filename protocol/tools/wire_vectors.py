#!/usr/bin/env python3
"""Independent reference encoder for the kneexo wire format (WIRE.md, "Test vectors").

It knows nothing of the Rust code: each vector is written here field by field with the
postcard primitives below, then framed with a from-scratch CRC-32C and COBS. Its output is
the vector section of WIRE.md, which `protocol/tests/vectors.rs` checks against the Rust
encoder and decoder. The schema id in the hello vectors is computed here too, from WIRE.md's
schema block by the algorithm of WIRE.md §10. Run:
python3 protocol/tools/wire_vectors.py > /tmp/vectors.md
"""
import os
import re

PROTOCOL_VERSION = 3

FNV_BASIS = 0xCBF29CE484222325
FNV_PRIME = 0x100000001B3
TAGS = {"bool": 0x11, "u8": 0x3D, "i16": 0x1D, "i32": 0x0D, "u16": 0x83, "u32": 0xD3, "u64": 0x13}


def fnv(h, data):
    for b in data:
        h = ((h ^ b) * FNV_PRIME) & 0xFFFFFFFFFFFFFFFF
    return h


def schema_id(wire_md):
    """WIRE.md §10: FNV-1a-64 over "kneexo" and the schema block's WireSchema, folded."""
    block = wire_md.split("```schema\n", 1)[1].split("```", 1)[0]
    lines = [l for l in block.split("\n") if l.strip()]
    base = len(lines[0]) - len(lines[0].lstrip())
    defs = {}
    name = None
    for line in lines:
        if len(line) - len(line.lstrip()) > base:
            defs[name] += " " + line.strip()
        else:
            name, body = line.strip().split(" = ", 1)
            defs[name] = body
    toks = {n: re.findall(r"[A-Za-z0-9_]+|[^\sA-Za-z0-9_]", b) for n, b in defs.items()}

    def ty(h, t, i):
        word = t[i]
        i += 1
        if word in TAGS:
            return fnv(h, [TAGS[word]]), i
        if word == "Option":
            h, i = ty(fnv(h, [0x6D]), t, i + 1)
            return h, i + 1
        if word == "newtype":
            h, i = ty(fnv(h, [0x9D]), t, i + 1)
            return h, i + 1
        if word == "[":
            _, j = ty(0, t, i)
            n = int(t[j + 1])
            h = fnv(h, [0xA7])
            for _ in range(n):
                h, _ = ty(h, t, i)
            return h, j + 3
        if word == "(":
            h = fnv(h, [0xA7])
            while True:
                h, i = ty(h, t, i)
                i += 1
                if t[i - 1] == ")":
                    return h, i
        if word == "struct":
            return fields(fnv(h, [0x7F]), t, i + 1)
        if word == "enum":
            h = fnv(h, [0xE9])
            i += 1
            while True:
                h = fnv(h, t[i].encode())
                i += 1
                if t[i] == "(":
                    h, i = ty(fnv(h, [0xDF]), t, i + 1)
                    i += 1
                elif t[i] == "{":
                    h, i = fields(fnv(h, [0x67]), t, i + 1)
                else:
                    h = fnv(h, [0xB5])
                i += 1
                if t[i - 1] == "}":
                    return h, i
        h, _ = ty(h, toks[word], 0)
        return h, i

    def fields(h, t, i):
        while t[i] != "}":
            h = fnv(h, t[i].encode())
            h, i = ty(h, t, i + 2)
            if t[i] == ",":
                i += 1
        return h, i + 1

    h, _ = ty(fnv(FNV_BASIS, b"kneexo"), ["WireSchema"], 0)
    return (h & 0xFFFFFFFF) ^ (h >> 32)


with open(os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "WIRE.md")) as f:
    SCHEMA_ID = schema_id(f.read())


def varint(n):
    """Unsigned LEB128, as postcard encodes u16/u32/u64."""
    out = bytearray()
    while True:
        b = n & 0x7F
        n >>= 7
        if n:
            out.append(b | 0x80)
        else:
            out.append(b)
            return bytes(out)


def zigzag(n):
    """Signed integers: zigzag, then varint."""
    return varint((n << 1) ^ (n >> 63) if n < 0 else n << 1)


def u8(n):
    return bytes([n])


def boolean(b):
    return b"\x01" if b else b"\x00"


def crc32c(data):
    crc = 0xFFFFFFFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = (crc >> 1) ^ 0x82F63B78 if crc & 1 else crc >> 1
    return crc ^ 0xFFFFFFFF


def cobs(data):
    out = bytearray([0])
    code_at, code = 0, 1
    for byte in data:
        if byte == 0:
            out[code_at] = code
            code_at, code = len(out), 1
            out.append(0)
        else:
            out.append(byte)
            code += 1
            if code == 0xFF:
                out[code_at] = code
                code_at, code = len(out), 1
                out.append(0)
    out[code_at] = code
    return bytes(out)


# The link byte of each link and direction (WIRE.md §1): covered by the CRC, never sent.
LINK_BYTE = {
    "host": 0x01,
    "device": 0x02,
    "sim": 0x03,
    "sim.reply": 0x04,
    "plant.sample": 0x05,
    "plant.outputs": 0x06,
}


def link_byte(name):
    for prefix in ("sim.reply", "plant.sample", "plant.outputs", "host", "device", "sim"):
        if name == prefix or name.startswith(prefix + "."):
            return LINK_BYTE[prefix]
    raise ValueError(f"no link for vector {name}")


def frame(payload, link):
    crc = crc32c(bytes([link]) + payload)
    return cobs(payload + crc.to_bytes(4, "little")) + b"\x00"


def cat(*parts):
    return b"".join(parts)


def host(request_id, variant, *body):
    return cat(varint(request_id), varint(variant), *body)


def device(seq, variant, *body):
    return cat(varint(seq), varint(variant), *body)


def event(seq, time_us, kind, *body):
    return device(seq, 4, varint(time_us), varint(kind), *body)


def leg(angle_mrad, vel_mrad_s, force_dn, phase):
    return cat(zigzag(angle_mrad), zigzag(vel_mrad_s), zigzag(force_dn), varint(phase))


# Enum indices, in declaration order (WIRE.md lists them).
MODE = {"Unassisted": 0, "Assisted": 1, "Bench": 2}
PHASE = {p: i for i, p in enumerate(
    ["Safe", "ReleaseAll", "Charging", "Charged", "Torque", "Damper", "AirReturn", "Holding", "Bench"])}
CAUSE = {c: i for i, c in enumerate(
    ["Command", "Vented", "SetpointReached", "RiseDetected", "StandingDetected", "SeatedDetected",
     "AirReturned", "TopUp", "Fault", "Watchdog", "EmergencyStop"])}
FAULT = {f: i for i, f in enumerate(
    ["ManifoldOverPressure", "CylinderOverPressure", "PressureSensor", "AngleSensorLeft",
     "AngleSensorRight", "ForceSensorLeft", "ForceSensorRight", "HeartbeatLost", "EmergencyStop",
     "PumpTimeout", "PumpNoRise", "AirLeak"])}
NACK = {n: i for i, n in enumerate(
    ["NotConnected", "VersionMismatch", "WrongMode", "NotDisarmed", "NotArmed", "AboveCeiling",
     "InvalidValue", "FaultLatched", "FaultPersists", "HeartbeatNotResumed", "NotCalibrated"])}
STORED_CALIBRATION = {"Valid": 0, "Missing": 1, "Corrupt": 2, "OtherVersion": 3}
BOARD = {"Mega2560": 0, "CortexM": 1, "HostSimulator": 2}
RESET_CAUSE = {c: i for i, c in enumerate(
    ["PowerOn", "External", "BrownOut", "Watchdog", "Jtag", "Unknown"])}
SENSOR = {"AngleLeft": 0, "AngleRight": 1, "Pressure": 2, "ForceLeft": 3, "ForceRight": 4}
VALVE = {"Left1": 0, "Left2": 1, "Right1": 2, "Right2": 3, "Pump": 4}
CHAMBER = {"PamLeft": 0, "PamRight": 1, "CylinderLeft": 2, "CylinderRight": 3, "Manifold": 4,
           "PumpLine": 5}
LEGS = {"Left": 0, "Right": 1, "Both": 2}
MOTION = {"Sit": 0, "StandUp": 1, "Stand": 2, "SitDown": 3}

CONFIG = cat(varint(421_325), varint(10_000),
             zigzag(1_500), zigzag(300), zigzag(400), varint(100), varint(800), varint(20),
             varint(250), varint(10))

# A calibration record: encoder zeros left, right; pressure zero; load-cell zeros left, right.
RECORD = cat(varint(1_100), varint(990), varint(98), varint(520), varint(505))

VECTORS = [
    ("host.hello", host(1, 0, varint(PROTOCOL_VERSION), varint(SCHEMA_ID))),
    ("host.heartbeat", host(2, 1)),
    ("host.set_mode", host(3, 2, varint(MODE["Assisted"]))),
    ("host.configure", host(4, 3, CONFIG)),
    ("host.arm", host(5, 4)),
    ("host.disarm", host(6, 5)),
    ("host.emergency_stop", host(7, 6)),
    ("host.clear_fault", host(8, 7)),
    ("host.ping", host(9, 8, varint(0xDEADBEEF))),
    ("host.bench", host(10, 9, u8(0b10_0011))),
    ("host.read_config", host(11, 10)),
    ("host.read_calibration", host(12, 11)),
    ("host.write_calibration", host(13, 12, RECORD)),
    ("device.hello_reply", device(0, 0, varint(1), varint(PROTOCOL_VERSION), varint(SCHEMA_ID), boolean(True),
                                  u8(0), u8(1), u8(0), varint(BOARD["HostSimulator"]),
                                  varint(1000), varint(RESET_CAUSE["Watchdog"]))),
    ("device.ack", device(1, 1, varint(3))),
    ("device.nack", device(2, 2, varint(4), varint(NACK["AboveCeiling"]))),
    ("device.nack.heartbeat_not_resumed", device(3, 2, varint(8),
                                                 varint(NACK["HeartbeatNotResumed"]))),
    ("device.config", device(48, 6, varint(11), CONFIG)),
    ("device.calibration", device(49, 7, varint(12), varint(STORED_CALIBRATION["Valid"]), RECORD)),
    ("device.calibration.missing", device(50, 7, varint(12),
                                          varint(STORED_CALIBRATION["Missing"]))),
    ("device.calibration.other_version", device(51, 7, varint(12),
                                                varint(STORED_CALIBRATION["OtherVersion"]),
                                                u8(2))),
    ("device.nack.not_calibrated", device(52, 2, varint(5), varint(NACK["NotCalibrated"]))),
    ("device.telemetry", device(1234, 3, varint(152_345_000),
                                leg(1867, -1520, 1890, PHASE["Torque"]),
                                leg(1859, -1498, 1874, PHASE["Torque"]),
                                varint(286_325), u8(0b00_0101), varint(MODE["Assisted"]),
                                boolean(True), varint(0), varint(212), varint(87), varint(0),
                                # link: rx_frames, the five receive-error kinds, tx_dropped
                                varint(1523), varint(0), varint(0), varint(0), varint(0),
                                varint(0), varint(0))),
    ("device.event.phase_changed", event(40, 150_001_000, 0, varint(0), varint(PHASE["Charged"]),
                                         varint(PHASE["Torque"]), varint(CAUSE["RiseDetected"]))),
    ("device.event.mode_changed", event(41, 1_000, 1, varint(MODE["Unassisted"]),
                                        varint(MODE["Assisted"]))),
    ("device.event.arm_changed", event(42, 2_000, 2, boolean(True))),
    ("device.event.fault_raised", event(43, 3_000, 3, varint(FAULT["HeartbeatLost"]))),
    ("device.event.fault_cleared", event(44, 4_000, 4, varint(FAULT["HeartbeatLost"]))),
    ("device.event.watchdog_expired", event(45, 5_000, 5, varint(251))),
    ("device.event.pump_changed", event(46, 6_000, 6, boolean(False), varint(7_212))),
    ("device.pong", device(47, 5, varint(9), varint(0xDEADBEEF))),
    ("sim.cue", cat(varint(1), varint(0), varint(LEGS["Both"]), varint(MOTION["StandUp"]),
                    varint(1_800))),
    ("sim.inject.leak", cat(varint(2), varint(1), varint(0), varint(CHAMBER["PamLeft"]),
                            varint(300))),
    ("sim.inject.valve_stuck", cat(varint(3), varint(1), varint(1), varint(VALVE["Right2"]),
                                   varint(1))),
    ("sim.inject.pump_weak", cat(varint(4), varint(1), varint(2), u8(40))),
    ("sim.inject.sensor_stuck", cat(varint(5), varint(1), varint(3), varint(SENSOR["Pressure"]))),
    ("sim.inject.sensor_offset", cat(varint(6), varint(1), varint(4), varint(SENSOR["AngleLeft"]),
                                     zigzag(-25))),
    ("sim.inject.sensor_noisy", cat(varint(7), varint(1), varint(5), varint(SENSOR["ForceRight"]),
                                    varint(12))),
    ("sim.inject.sensor_disconnected", cat(varint(8), varint(1), varint(6),
                                           varint(SENSOR["AngleRight"]))),
    ("sim.clear_faults", cat(varint(9), varint(2))),
    ("sim.status", cat(varint(10), varint(3))),
    ("sim.reset", cat(varint(11), varint(4), varint(1), u8(1), varint(1_618_443),
                      varint(150_000), zigzag(-20_000), varint(2_000), varint(7))),
    ("sim.set_link", cat(varint(12), varint(5), varint(115_200), varint(100_000), varint(0),
                         varint(1_000), varint(5_000), varint(3))),
    ("sim.get_link", cat(varint(13), varint(6))),
    ("sim.get_link_counters", cat(varint(14), varint(7))),
    ("sim.cut_link", cat(varint(15), varint(8), varint(600))),
    ("sim.reply.ack", cat(varint(0), varint(1))),
    ("sim.reply.nack", cat(varint(1), varint(2), varint(0))),
    ("sim.reply.status", cat(varint(2), varint(10), varint(12_500_000), zigzag(1867), zigzag(0),
                             u8(1))),
    ("sim.reply.link", cat(varint(3), varint(13), varint(115_200), varint(100_000), varint(0),
                           varint(1_000), varint(5_000), varint(3))),
    ("sim.reply.link_counters", cat(varint(4), varint(14), varint(3_644), varint(7), varint(0),
                                    varint(0), varint(0), varint(75_661), varint(57), varint(9),
                                    varint(6), varint(0), varint(3_412))),
    ("plant.sample", cat(varint(0), varint(4242), varint(2889), varint(2889), varint(392),
                         varint(526), varint(526))),
    ("plant.outputs", cat(varint(0), varint(4242), u8(0b10_1010))),
]


def hexs(b):
    return " ".join(f"{x:02x}" for x in b)


def main():
    for name, payload in VECTORS:
        print(f"vector:  {name}")
        print(f"payload: {hexs(payload)}")
        print(f"frame:   {hexs(frame(payload, link_byte(name)))}")
        print()


if __name__ == "__main__":
    main()
