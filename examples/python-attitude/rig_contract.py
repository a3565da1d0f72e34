"""The rig's message layouts (contract/src/msg.rs) as ctypes Structures, for iceoryx2's Python
bindings.

iceoryx2 matches a service's payload by type name, size and alignment: each Structure's
``type_name()`` is the Rust ``#[type_name]`` (``rig::PlantState`` ...), and its fields are the
``#[repr(C)]`` fields in order, so ctypes lays them out as the Rust compiler does. The Rust test
tests/python_attitude.rs dumps the Rust layouts (every field's offset, each struct's size and
alignment) and ``attitude.py --check-layout FILE`` compares them with these.
"""

import ctypes

# rig_contract::msg::LAYOUT_VERSION: bumped with any layout change; peers with another refuse.
LAYOUT_VERSION = 5
# Sentinel for "no such sequence number yet" (u64::MAX).
NO_SEQ = 0xFFFF_FFFF_FFFF_FFFF

u32 = ctypes.c_uint32
u64 = ctypes.c_uint64
i64 = ctypes.c_int64
f64 = ctypes.c_double


def _f64s(n):
    return f64 * n


class _Message(ctypes.Structure):
    """A message: its iceoryx2 type name, and a readable repr."""

    TYPE_NAME = ""

    @classmethod
    def type_name(cls):
        return cls.TYPE_NAME

    def __repr__(self):
        parts = []
        for name, _ in self._fields_:
            v = getattr(self, name)
            if isinstance(v, ctypes.Array):
                v = list(v)
            parts.append(f"{name}={v!r}")
        return f"{type(self).__name__}({', '.join(parts)})"


class Header(_Message):
    TYPE_NAME = "rig::Header"
    _fields_ = [("seq", u64), ("sim_time_ns", u64), ("mono_time_ns", u64)]


class PlantState(_Message):
    TYPE_NAME = "rig::PlantState"
    _fields_ = [
        ("header", Header),
        ("step", u64),
        ("position_m", _f64s(3)),
        ("velocity_m_s", _f64s(3)),
        ("euler_rad", _f64s(3)),
        ("body_rate_rad_s", _f64s(3)),
        ("attitude_wxyz", _f64s(4)),
        ("rotor_rpm", _f64s(4)),
        ("cmd_seq", u64),
        ("cmd_effect_step", u64),
        ("flags", u32),
        ("_reserved", u32),
    ]


class AttitudeSetpoint(_Message):
    TYPE_NAME = "rig::AttitudeSetpoint"
    _fields_ = [
        ("header", Header),
        ("source_state_seq", u64),
        ("euler_ref_rad", _f64s(3)),
        ("euler_rate_ref_rad_s", _f64s(3)),
        ("thrust_vertical_n", f64),
        ("flags", u32),
        ("_reserved", u32),
    ]


class RotorCommand(_Message):
    TYPE_NAME = "rig::RotorCommand"
    _fields_ = [
        ("header", Header),
        ("source_state_seq", u64),
        ("source_state_sim_time_ns", u64),
        ("source_state_mono_time_ns", u64),
        ("setpoint_seq", u64),
        ("wrench_demand", _f64s(4)),
        ("rotor_rpm_unclamped", _f64s(4)),
        ("rotor_rpm", _f64s(4)),
        ("saturated_mask", u32),
        ("_reserved", u32),
    ]


class AxisInternals(_Message):
    TYPE_NAME = "rig::AxisInternals"
    _fields_ = [("e", f64), ("e_dot", f64), ("s", f64), ("u", f64), ("u_applied", f64)]


class AttitudeInternals(_Message):
    TYPE_NAME = "rig::AttitudeInternals"
    _fields_ = [
        ("header", Header),
        ("source_state_seq", u64),
        ("roll", AxisInternals),
        ("pitch", AxisInternals),
        ("yaw", AxisInternals),
        ("thrust_n", f64),
        ("thrust_applied_n", f64),
    ]


# rig_contract::msg::control
CONTROL_START = 1
CONTROL_STOP = 2


class RunControl(_Message):
    TYPE_NAME = "rig::RunControl"
    _fields_ = [
        ("header", Header),
        ("command", u32),
        ("layout_version", u32),
        ("t0_mono_ns", u64),
        ("t0_utc_ns", u64),
    ]


# rig_contract::msg::Role
ROLE_ATTITUDE = 2
ROLE_POSITION = 3


class Ready(_Message):
    TYPE_NAME = "rig::Ready"
    _fields_ = [("header", Header), ("role", u32), ("layout_version", u32), ("pid", u64)]


# rig_contract::msg::release_flags
RELEASE_END = 1


class LoopRelease(_Message):
    """Lockstep: the plant releases the loop once (docs/contract.md section 7)."""

    TYPE_NAME = "rig::LoopRelease"
    _fields_ = [
        ("header", Header),
        ("answer_seq", u64),
        ("state_seq", u64),
        ("setpoint_seq", u64),
        ("step", u64),
        ("input_step", u64),
        ("effect_step", u64),
        ("flags", u32),
        ("role", u32),
    ]


# Every message this process uses, for the layout check.
ALL = [Header, PlantState, AttitudeSetpoint, RotorCommand, AxisInternals, AttitudeInternals, RunControl, Ready,
       LoopRelease]


def layout(cls):
    """``{"size", "align", "fields": [[name, offset], ...]}`` of one Structure, fields in order."""
    return {
        "size": ctypes.sizeof(cls),
        "align": ctypes.alignment(cls),
        "fields": [[name, getattr(cls, name).offset] for name, _ in cls._fields_],
    }


def check_layout(rust):
    """Differences between these layouts and ``rust`` (``{type name: layout}``, as the Rust test
    writes it); empty when every type, field, offset, size and alignment agrees."""
    problems = []
    for cls in ALL:
        name = cls.type_name()
        r = rust.get(name)
        if r is None:
            problems.append(f"{name}: not in the Rust layouts")
            continue
        p = layout(cls)
        for key in ("size", "align"):
            if p[key] != r[key]:
                problems.append(f"{name}: {key} {p[key]} here, {r[key]} in Rust")
        mine, theirs = [f for f, _ in p["fields"]], [f for f, _ in r["fields"]]
        if mine != theirs:
            problems.append(f"{name}: fields {mine} here, {theirs} in Rust")
        offsets = dict(p["fields"])
        for field, off in r["fields"]:
            if field in offsets and offsets[field] != off:
                problems.append(f"{name}.{field}: offset {offsets[field]} here, {off} in Rust")
    for name in rust:
        if name not in {c.type_name() for c in ALL}:
            problems.append(f"{name}: in the Rust layouts, not here")
    return problems
