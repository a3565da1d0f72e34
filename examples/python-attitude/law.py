"""Chapter 7's attitude law (CSMC, eq 7.2) and the rig's mixer, in numpy.

The same arithmetic as the Rust it mirrors, in the same order wherever the order changes the
rounding, so the outputs agree with ``attitude_ctl::AttitudeController`` to the last bits:

- attitude-ctl/src/law/smc.rs ``Smc::Ch7``: per axis ``e = angle - ref``, ``s = a e + e_dot``,
  ``u = -k1 sat(s / eps) - k2 e_dot`` (``e_dot`` the body rate, or body rate minus the reference
  rate with ``[attitude] error_rate = "rate_error"``);
- attitude-ctl/src/lib.rs ``AttitudeController::update``: collective ``T / max(cos(roll) cos(pitch), 0.5)``;
- attitude-ctl/src/mixer.rs ``Mixer::mix``: inverse of eq 2.24, signed square root, each rotor
  clamped to ``[0, rotor_max_rpm]``, the saturated mask, the wrench the clamped rotors give.

Parameters come from the run's scenario TOML (the ``scenario.toml`` a run folder holds has every
field; a hand-written scenario gets the same defaults as the Rust ``Scenario``).
"""

import math
import tomllib

import numpy as np

# contract/src/scenario/plant.rs: the thesis's nominal vehicle and rotor constants, the defaults of
# `[nominal]` (evaluated as the Rust consts are, left to right).
GRAVITY_M_S2 = 9.81
ROTOR_MAX_RPM = 7000.0
THRUST_COEFF = 2.0 * 1.0 * GRAVITY_M_S2 / (4.0 * 7000.0 * 7000.0)
TORQUE_COEFF = 0.016 * THRUST_COEFF
THESIS_NOMINAL = {
    "mass_kg": 1.0,
    "arm_m": 0.25,
    "inertia_kg_m2": [0.05, 0.05, 0.09],
    "thrust_coeff_n_per_rpm2": THRUST_COEFF,
    "torque_coeff_nm_per_rpm2": TORQUE_COEFF,
    "rotor_max_rpm": ROTOR_MAX_RPM,
    "gravity_m_s2": GRAVITY_M_S2,
}
AXES = ("roll", "pitch", "yaw")

# Mixer rows (mixer.rs): W_i = (U1 +- U2 +- U3 +- U4) / 4, as columns of signs for U2, U3, U4.
_MIX_SIGNS = np.array([[1.0, -1.0, -1.0], [-1.0, 1.0, -1.0], [-1.0, -1.0, 1.0], [1.0, 1.0, 1.0]])
# Eq 2.24 forward (mixer.rs `wrench`): row i's signs of w0..w3.
_WRENCH_SIGNS = np.array([[1.0, 1.0, 1.0, 1.0], [1.0, -1.0, -1.0, 1.0], [-1.0, 1.0, -1.0, 1.0], [-1.0, -1.0, 1.0, 1.0]])


class ScenarioError(Exception):
    """A scenario this law cannot fly (another law or plant), with the reason."""


def period_ns(rate_hz):
    """contract/src/time.rs: 1e9 / rate when it divides evenly, else None."""
    return 1_000_000_000 // rate_hz if rate_hz > 0 and 1_000_000_000 % rate_hz == 0 else None


class Scenario:
    """What the attitude loop needs of a scenario: the ch7 gains, the nominal model, the timing
    and the mode."""

    def __init__(self, doc, source="scenario"):
        plant = doc.get("plant", {})
        if set(plant) != {"quadrotor"}:
            raise ScenarioError(f"{source}: the plant is `{', '.join(plant) or 'none'}`; this example flies the quadrotor only")
        attitude = doc.get("attitude", {})
        law = attitude.get("law", {})
        if set(law) != {"ch7"}:
            raise ScenarioError(
                f"{source}: attitude.law is `{', '.join(law) or 'none'}`; this example implements chapter 7's "
                "CSMC only ([attitude.law.ch7]): fly another law with the rig's own attitude loop"
            )
        gains = law["ch7"]
        for axis in AXES:
            g = gains.get(axis)
            if g is None:
                raise ScenarioError(f"{source}: attitude.law.ch7.{axis} is missing: the quadrotor has that axis")
            for key in ("a", "k1", "k2", "eps"):
                if not isinstance(g.get(key), (int, float)):
                    raise ScenarioError(f"{source}: attitude.law.ch7.{axis}.{key} is missing or not a number")
        self.gains = {axis: {k: float(gains[axis][k]) for k in ("a", "k1", "k2", "eps")} for axis in AXES}
        self.error_rate = attitude.get("error_rate", "body_rate")
        if self.error_rate not in ("body_rate", "rate_error"):
            raise ScenarioError(f"{source}: attitude.error_rate `{self.error_rate}` is neither body_rate nor rate_error")
        nominal = dict(THESIS_NOMINAL)
        nominal.update(doc.get("nominal") or {})
        self.nominal = nominal
        timing = plant["quadrotor"].get("timing", {})
        self.step_ns = int(timing.get("step_ns", 100_000))
        self.plant_period_ns = period_ns(int(timing.get("rate_hz", 1000))) or self.step_ns
        self.attitude_period_ns = period_ns(int(attitude.get("rate_hz", 1000))) or self.step_ns
        self.mode = doc.get("rig", {}).get("mode", "realtime")
        sensors = doc.get("sensors")
        # rig_contract::topic::loop_state: the estimate when the sensors feed the loops.
        self.state_topic = "estimator/state" if sensors is not None and sensors.get("feed_loops", True) else "plant/state"

    @classmethod
    def load(cls, path):
        with open(path, "rb") as f:
            try:
                doc = tomllib.load(f)
            except tomllib.TOMLDecodeError as e:
                raise ScenarioError(f"{path}: {e}") from None
        return cls(doc, str(path))

    def hover_thrust_n(self):
        """m0 g of the nominal model: the vertical thrust before the first setpoint (contract 5)."""
        return float(self.nominal["mass_kg"]) * float(self.nominal["gravity_m_s2"])


class Output:
    """One sample's result: the RotorCommand's fields and the AttitudeInternals'."""

    __slots__ = ("wrench_demand", "rotor_rpm_unclamped", "rotor_rpm", "saturated_mask", "e", "e_dot", "s", "u",
                 "u_applied", "thrust_n", "thrust_applied_n")

    def finite(self):
        return bool(
            np.isfinite(self.wrench_demand).all()
            and np.isfinite(self.rotor_rpm_unclamped).all()
            and np.isfinite(self.rotor_rpm).all()
            and np.isfinite(self.e).all()
            and np.isfinite(self.e_dot).all()
            and np.isfinite(self.s).all()
            and np.isfinite(self.u).all()
            and np.isfinite(self.u_applied).all()
            and math.isfinite(self.thrust_n)
            and math.isfinite(self.thrust_applied_n)
        )


class Ch7Law:
    """The CSMC attitude law on roll, pitch and yaw, then the mixer. Stateless."""

    def __init__(self, scenario):
        g = scenario.gains
        self.a = np.array([g[x]["a"] for x in AXES])
        self.neg_k1 = -np.array([g[x]["k1"] for x in AXES])
        self.k2 = np.array([g[x]["k2"] for x in AXES])
        self.eps = np.array([g[x]["eps"] for x in AXES])
        self.rate_error = scenario.error_rate == "rate_error"
        n = scenario.nominal
        self.kt = float(n["thrust_coeff_n_per_rpm2"])
        self.kq = float(n["torque_coeff_nm_per_rpm2"])
        self.rotor_max_rpm = float(n["rotor_max_rpm"])
        self.wrench_coeffs = np.array([self.kt, self.kt, self.kt, self.kq])

    def update(self, euler_rad, body_rate_rad_s, euler_ref_rad, euler_rate_ref_rad_s, thrust_vertical_n):
        """One sample from the state's Euler angles and body rates and the setpoint's references,
        rates and vertical thrust (each a sequence of 3 floats but the thrust)."""
        angle = np.asarray(euler_rad, dtype=np.float64)
        rate = np.asarray(body_rate_rad_s, dtype=np.float64)
        e = angle - np.asarray(euler_ref_rad, dtype=np.float64)
        e_dot = rate - np.asarray(euler_rate_ref_rad_s, dtype=np.float64) if self.rate_error else rate
        s = self.a * e + e_dot
        # -k1 sat(s / eps) - k2 e_dot, sat the clamp to [-1, 1].
        u = self.neg_k1 * np.clip(s / self.eps, -1.0, 1.0) - self.k2 * e_dot

        # Collective: the vertical demand over the tilt (math.cos is libm's, as Rust's f64::cos).
        tilt = max(math.cos(float(angle[0])) * math.cos(float(angle[1])), 0.5)
        thrust = float(thrust_vertical_n) / tilt
        wrench = np.array([thrust, u[0], u[1], u[2]])

        # Mixer: U1..U3 = u / KT, U4 = u4 / KQ, W_i = (((U1 +- U2) +- U3) +- U4) / 4.
        big_u = wrench / self.wrench_coeffs
        w = (((big_u[0] + _MIX_SIGNS[:, 0] * big_u[1]) + _MIX_SIGNS[:, 1] * big_u[2]) + _MIX_SIGNS[:, 2] * big_u[3]) / 4.0
        unclamped = np.copysign(np.sqrt(np.abs(w)), w)  # signum(w) sqrt(|w|)
        rpm = np.clip(unclamped, 0.0, self.rotor_max_rpm)
        mask = 0
        for i in range(4):
            if rpm[i] != unclamped[i]:
                mask |= 1 << i
        sq = rpm * rpm
        f = _WRENCH_SIGNS
        applied = self.wrench_coeffs * (((f[:, 0] * sq[0] + f[:, 1] * sq[1]) + f[:, 2] * sq[2]) + f[:, 3] * sq[3])

        out = Output()
        out.wrench_demand = wrench
        out.rotor_rpm_unclamped = unclamped
        out.rotor_rpm = rpm
        out.saturated_mask = mask
        out.e, out.e_dot, out.s, out.u = e, e_dot, s, u
        out.u_applied = applied[1:]
        out.thrust_n = thrust
        out.thrust_applied_n = float(applied[0])
        return out


def _main(argv):
    """``law.py SCENARIO IN.json OUT.json``: the law on each input of IN (a list of objects with
    euler_rad, body_rate_rad_s, euler_ref_rad, euler_rate_ref_rad_s, thrust_vertical_n), every
    output written to OUT; the Rust test compares them with attitude_ctl's."""
    import json
    import sys

    if len(argv) != 3:
        print("usage: law.py SCENARIO IN.json OUT.json", file=sys.stderr)
        return 2
    try:
        law = Ch7Law(Scenario.load(argv[0]))
    except ScenarioError as e:
        print(f"law.py: {e}", file=sys.stderr)
        return 2
    with open(argv[1]) as f:
        inputs = json.load(f)
    outputs = []
    for x in inputs:
        o = law.update(x["euler_rad"], x["body_rate_rad_s"], x["euler_ref_rad"], x["euler_rate_ref_rad_s"],
                       x["thrust_vertical_n"])
        outputs.append({
            "wrench_demand": o.wrench_demand.tolist(),
            "rotor_rpm_unclamped": o.rotor_rpm_unclamped.tolist(),
            "rotor_rpm": o.rotor_rpm.tolist(),
            "saturated_mask": o.saturated_mask,
            "e": o.e.tolist(),
            "e_dot": o.e_dot.tolist(),
            "s": o.s.tolist(),
            "u": o.u.tolist(),
            "u_applied": o.u_applied.tolist(),
            "thrust_n": o.thrust_n,
            "thrust_applied_n": o.thrust_applied_n,
        })
    with open(argv[2], "w") as f:
        json.dump(outputs, f)
    return 0


if __name__ == "__main__":
    import sys

    sys.exit(_main(sys.argv[1:]))
