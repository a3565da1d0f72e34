#!/usr/bin/env python3
"""An external attitude loop in Python: chapter 7's CSMC law (law.py) joining a rig run through
iceoryx2's own Python bindings, following docs/contract.md.

    attitude.py --run-id ID --scenario FILE       (or env RIG_RUN_ID / RIG_SCENARIO)
    attitude.py --check-layout LAYOUTS.json       (compare rig_contract.py with the Rust layouts)

Realtime runs: release on the absolute grid t0 + plant period / 2 + n * attitude period, take the
newest state and setpoint, publish the internals then the command. Lockstep runs: one answer per
`attitude/release` message, in order, computed from the state and setpoint it names. Exit 0 on the
launcher's STOP, or on SIGTERM / SIGINT.
"""

import argparse
import ctypes
import ctypes.util
import errno
import gc
import json
import os
import signal
import sys
import time
from collections import OrderedDict

import rig_contract as rc
from law import Ch7Law, Scenario, ScenarioError

PROG = "python-attitude"


class Fatal(Exception):
    """An error that ends the process with exit code 2."""


# --- clocks ---------------------------------------------------------------------------------

def now_ns():
    """CLOCK_MONOTONIC, ns: the clock of every stamp and of the run's t0_mono_ns."""
    return time.clock_gettime_ns(time.CLOCK_MONOTONIC)


class _Timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


_libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
_clock_nanosleep = _libc.clock_nanosleep
_clock_nanosleep.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.POINTER(_Timespec), ctypes.POINTER(_Timespec)]
_clock_nanosleep.restype = ctypes.c_int
_TIMER_ABSTIME = 1


def sleep_until(t_ns, stopping):
    """Absolute sleep on CLOCK_MONOTONIC (clock_nanosleep with TIMER_ABSTIME, through ctypes,
    which lets go of the GIL): a late wake does not shift later releases. Returns early when a
    signal asked to stop."""
    ts = _Timespec(t_ns // 1_000_000_000, t_ns % 1_000_000_000)
    while not stopping():
        rc_ = _clock_nanosleep(time.CLOCK_MONOTONIC, _TIMER_ABSTIME, ctypes.byref(ts), None)
        if rc_ != errno.EINTR:
            return


# --- iceoryx2 ports (contract sections 2 and 3) -----------------------------------------------

class Ports:
    def __init__(self, iox2, run_id):
        self.iox2 = iox2
        self.run_id = run_id
        iox2.set_log_level(iox2.LogLevel.Error)
        config = iox2.config.default()
        config.global_cfg.prefix = iox2.FileName.new("rig_")
        try:
            self.node = (
                iox2.NodeBuilder.new()
                .name(iox2.NodeName.new(f"{PROG}-{run_id}"))
                .config(config)
                # Our own SIGTERM / SIGINT handlers stop the loop; iceoryx2 should not take them.
                .signal_handling_mode(iox2.SignalHandlingMode.Disabled)
                .create(iox2.ServiceType.Ipc)
            )
        except Exception as e:
            raise Fatal(f"cannot create the iceoryx2 node: {e!r}") from None

    def channel(self, topic, msg_type):
        """The publish-subscribe service and the event service of `rig/<run>/<topic>`, opened
        with exactly the contract's settings."""
        iox2 = self.iox2
        name = iox2.ServiceName.new(f"rig/{self.run_id}/{topic}")
        try:
            ps = (
                self.node.service_builder(name)
                .publish_subscribe(msg_type)
                .max_publishers(8)
                .max_subscribers(10)
                .max_nodes(12)
                .subscriber_max_buffer_size(1024)
                .history_size(0)
                .enable_safe_overflow(True)
                .open_or_create()
            )
        except Exception as e:
            raise Fatal(f"{topic}: {e!r}") from None
        try:
            ev = (
                self.node.service_builder(name)
                .event()
                .max_notifiers(12)
                .max_listeners(12)
                .max_nodes(12)
                .open_or_create()
            )
        except Exception as e:
            raise Fatal(f"{topic} (event): {e!r}") from None
        return ps, ev

    def output(self, topic, msg_type):
        return Out(*self.channel(topic, msg_type))

    def input(self, topic, msg_type, buffer):
        return In(self.iox2, *self.channel(topic, msg_type), msg_type, buffer)


class Out:
    def __init__(self, ps, ev):
        self.publisher = ps.publisher_builder().create()
        self.notifier = ev.notifier_builder().create()

    def send(self, msg):
        """Copy, send, wake the subscribers (every sample is followed by a notification)."""
        self.publisher.send_copy(msg)
        self.notifier.notify()


class In:
    def __init__(self, iox2, ps, ev, msg_type, buffer):
        self.iox2 = iox2
        self.subscriber = ps.subscriber_builder().buffer_size(buffer).create()
        self.listener = ev.listener_builder().create()
        self.type = msg_type
        self.size = ctypes.sizeof(msg_type)

    def receive(self):
        """The next sample, copied out of shared memory, or None."""
        s = self.subscriber.receive()
        if s is None:
            return None
        m = self.type()
        ctypes.memmove(ctypes.byref(m), s.payload_ptr, self.size)
        s.delete()
        return m

    def newest(self):
        """The newest sample since the last call (drains the subscriber and the wake-ups)."""
        last = None
        while (m := self.receive()) is not None:
            last = m
        self.listener.try_wait()
        return last

    def wait(self, timeout_s):
        """Sleeps until a notification arrives or timeout_s passes."""
        self.listener.timed_wait(self.iox2.Duration.from_secs_f64(timeout_s))


# --- messages --------------------------------------------------------------------------------

def finite_state(x):
    import math

    return all(
        math.isfinite(v)
        for arr in (x.position_m, x.velocity_m_s, x.euler_rad, x.body_rate_rad_s, x.attitude_wxyz, x.rotor_rpm)
        for v in arr
    )


def finite_setpoint(p):
    import math

    return all(math.isfinite(v) for v in (*p.euler_ref_rad, *p.euler_rate_ref_rad_s, p.thrust_vertical_n))


def hover_setpoint(scenario):
    """Level at m0 g until the position loop's first setpoint (contract section 5)."""
    sp = rc.AttitudeSetpoint()
    sp.header.seq = rc.NO_SEQ
    sp.source_state_seq = rc.NO_SEQ
    sp.thrust_vertical_n = scenario.hover_thrust_n()
    return sp


def compute(law, x, sp, seq, always=False):
    """The law on state x and setpoint sp: (internals, command), both numbered seq; None when an
    output is not finite (the plant would refuse it) unless `always` (lockstep: the plant refuses
    and counts it, and the answer keeps the run going)."""
    out = law.update(x.euler_rad, x.body_rate_rad_s, sp.euler_ref_rad, sp.euler_rate_ref_rad_s, sp.thrust_vertical_n)
    if not always and not out.finite():
        return None
    header = rc.Header(seq, x.header.sim_time_ns, now_ns())
    internals = rc.AttitudeInternals(header=header, source_state_seq=x.header.seq, thrust_n=out.thrust_n,
                                     thrust_applied_n=out.thrust_applied_n)
    for i, axis in enumerate((internals.roll, internals.pitch, internals.yaw)):
        axis.e = out.e[i]
        axis.e_dot = out.e_dot[i]
        axis.s = out.s[i]
        axis.u = out.u[i]
        axis.u_applied = out.u_applied[i]
    cmd = rc.RotorCommand(header=header, source_state_seq=x.header.seq, source_state_sim_time_ns=x.header.sim_time_ns,
                          source_state_mono_time_ns=x.header.mono_time_ns, setpoint_seq=sp.header.seq,
                          saturated_mask=out.saturated_mask)
    cmd.wrench_demand[:] = out.wrench_demand.tolist()
    cmd.rotor_rpm_unclamped[:] = out.rotor_rpm_unclamped.tolist()
    cmd.rotor_rpm[:] = out.rotor_rpm.tolist()
    return internals, cmd


# --- the process -----------------------------------------------------------------------------

class Loop:
    def __init__(self, args):
        self.scenario = Scenario.load(args.scenario)
        self.law = Ch7Law(self.scenario)
        self.run_id = args.run_id
        self.stop_requested = False
        import iceoryx2

        p = Ports(iceoryx2, self.run_id)
        self.ports = p
        s = self.scenario
        lockstep = s.mode == "lockstep"
        # Ports first, then Ready (contract section 4), so nothing published after START is missed.
        # Lockstep keeps every state and setpoint until a release names it: room for many.
        self.states = p.input(s.state_topic, rc.PlantState, 1024 if lockstep else 16)
        self.setpoints = p.input("position/attitude_setpoint", rc.AttitudeSetpoint, 1024 if lockstep else 16)
        self.releases = p.input("attitude/release", rc.LoopRelease, 1024) if lockstep else None
        self.commands = p.output("attitude/rotor_command", rc.RotorCommand)
        self.internals = p.output("attitude/internals", rc.AttitudeInternals)
        self.control = p.input("run/control", rc.RunControl, 16)
        self.ready = p.output("run/ready", rc.Ready)
        self.sent = 0

    def stopping(self):
        return self.stop_requested

    def on_signal(self, signum, _frame):
        self.stop_requested = True

    def control_says_stop(self):
        while (c := self.control.receive()) is not None:
            if c.command == rc.CONTROL_STOP:
                return True
        self.control.listener.try_wait()
        return False

    def join(self):
        """Ready every ~10 ms until START; the START message, or None on STOP / a signal."""
        me = rc.Ready(role=rc.ROLE_ATTITUDE, layout_version=rc.LAYOUT_VERSION, pid=os.getpid())
        deadline = now_ns() + 120_000_000_000
        while not self.stop_requested:
            self.ready.send(me)
            time.sleep(0.01)
            while (c := self.control.receive()) is not None:
                if c.command == rc.CONTROL_START:
                    if c.layout_version != rc.LAYOUT_VERSION:
                        raise Fatal(f"the rig speaks layout {c.layout_version} and this process {rc.LAYOUT_VERSION}")
                    return c
                if c.command == rc.CONTROL_STOP:
                    return None
            if now_ns() > deadline:
                raise Fatal(f"run `{self.run_id}` did not start within 120 s")
        return None

    def publish(self, pair):
        internals, cmd = pair
        self.internals.send(internals)  # whoever has the command has its internals
        self.commands.send(cmd)
        self.sent += 1

    def realtime(self, start):
        """Contract section 6: absolute releases half a plant period after the plant's."""
        s = self.scenario
        t0 = start.t0_mono_ns + s.plant_period_ns // 2
        period = s.attitude_period_ns
        sp = hover_setpoint(s)
        state = None
        seq = 0
        cycle = 0
        while not self.stop_requested:
            sleep_until(t0 + cycle * period, self.stopping)
            cycle += 1
            if self.stop_requested or self.control_says_stop():
                break
            x = self.states.newest()
            if x is not None and finite_state(x):
                state = x
            p = self.setpoints.newest()
            if p is not None and finite_setpoint(p):
                sp = p
            if state is None:
                continue  # nothing to fly before the first state
            pair = compute(self.law, state, sp, seq)
            if pair is None:
                continue  # the plant would refuse it; its watchdog acts if this goes on
            seq += 1
            self.publish(pair)

    def take(self, inp, kept, seq, what, release):
        """The message numbered seq on inp: from kept (the recent ones by seq) or, waiting for it,
        from the subscriber. None on STOP or a signal."""
        deadline = time.monotonic() + 150.0
        while True:
            while (m := inp.receive()) is not None:
                kept[m.header.seq] = m
                if len(kept) > 1024:
                    kept.popitem(last=False)
            m = kept.get(seq)
            if m is not None:
                return m
            if self.stop_requested or self.control_says_stop():
                return None
            if time.monotonic() > deadline:
                raise Fatal(f"release {release.header.seq}: {what} {seq} never arrived")
            inp.wait(0.02)

    def lockstep(self):
        """Contract section 7: one answer per release of `attitude/release`, in order."""
        hover = hover_setpoint(self.scenario)
        states, setpoints = OrderedDict(), OrderedDict()
        expected = 0
        while not self.stop_requested:
            r = self.releases.receive()
            if r is None:
                if self.control_says_stop():
                    return
                self.releases.wait(0.02)
                continue
            if r.header.seq != expected:
                raise Fatal(f"release {r.header.seq} arrived where {expected} was due (releases were lost)")
            expected += 1
            if r.flags & rc.RELEASE_END:
                break
            x = self.take(self.states, states, r.state_seq, "state", r)
            if x is None:
                return
            if r.setpoint_seq == rc.NO_SEQ:
                sp = hover
            else:
                sp = self.take(self.setpoints, setpoints, r.setpoint_seq, "setpoint", r)
                if sp is None:
                    return
            self.publish(compute(self.law, x, sp, r.answer_seq, always=True))
        # END: nothing more to compute; exit on STOP.
        while not self.stop_requested and not self.control_says_stop():
            self.control.wait(0.05)


def parse_args(argv):
    ap = argparse.ArgumentParser(prog="attitude.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("--run-id", default=os.environ.get("RIG_RUN_ID"), help="the run's id (env RIG_RUN_ID)")
    ap.add_argument("--scenario", default=os.environ.get("RIG_SCENARIO"),
                    help="the run's scenario.toml (env RIG_SCENARIO)")
    ap.add_argument("--check-layout", metavar="FILE",
                    help="compare rig_contract.py's layouts with the Rust ones in FILE (JSON) and exit")
    return ap.parse_args(argv)


def check_layout(path):
    with open(path) as f:
        rust = json.load(f)
    problems = rc.check_layout(rust)
    for p in problems:
        print(f"{PROG}: layout mismatch: {p}", file=sys.stderr)
    if problems:
        return 1
    print(f"{PROG}: {len(rc.ALL)} layouts agree with {path}")
    return 0


def main(argv):
    args = parse_args(argv)
    if args.check_layout:
        return check_layout(args.check_layout)
    if not args.run_id or not args.scenario:
        print(f"{PROG}: usage: attitude.py --run-id ID --scenario FILE (or env RIG_RUN_ID / RIG_SCENARIO)",
              file=sys.stderr)
        return 2
    try:
        loop = Loop(args)
        signal.signal(signal.SIGTERM, loop.on_signal)
        signal.signal(signal.SIGINT, loop.on_signal)
        start = loop.join()
        if start is None:
            return 0
        s = loop.scenario
        print(f"{PROG}: joined run {args.run_id} ({s.mode}) at 1/{1e9 / s.attitude_period_ns:g} s", file=sys.stderr)
        # What was built to join stays; the loop makes only short-lived, acyclic objects.
        gc.collect()
        gc.freeze()
        if s.mode == "lockstep":
            loop.lockstep()
        else:
            loop.realtime(start)
        print(f"{PROG}: stopped after {loop.sent} commands", file=sys.stderr)
        return 0
    except KeyboardInterrupt:  # a Ctrl-C before the handlers were in place
        return 0
    except (Fatal, ScenarioError, OSError) as e:
        print(f"{PROG}: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
