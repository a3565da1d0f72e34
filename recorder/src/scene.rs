//! The 3D view of a run: the vehicle, its rotors and targets as Foxglove scene messages.
//!
//! [`Scene`] is pure: it sees the rig messages the log gets ([`Scene::observe`]) and appends the
//! viewer messages due ([`ViewerMessage`], each with its topic); the MCAP sink and the live view
//! write them like any other channel.
//!
//! - **Rate.** One frame (`/tf`, `/pose`, `/scene`, in that order) on the first true plant state
//!   (`plant/state`, never `estimator/state`) of each [`FRAME_PERIOD_NS`] slot of sim time: 50 Hz,
//!   decided on `header.sim_time_ns`, so `rig sim`, lockstep and realtime draw the same frames, and
//!   a plant slower than 50 Hz gets one frame per state. The full-rate topics stay for the plots.
//! - **Frames.** `world` (fixed, z up) and `base_link` (the vehicle: translation = position,
//!   rotation = `attitude_wxyz`). The quadrotor's rotor frames `rotor_1`..`rotor_4` sit on
//!   `base_link` and never move: [`Scene::start`] sends them once on `/tf_static`, with a
//!   `/tf` for `base_link` at the scenario's initial state, so the frame tree exists before the
//!   first state.
//! - **Quadrotor.** The X frame of the thesis (eq 2.24, `docs/decisions/0002`): rotor 1
//!   front-left, 2 rear-right, 3 front-right, 4 rear-left. `arm_m` is the moment arm about body x
//!   and y, so rotor i sits at `(±arm, ±arm, 0)` of the plant's *true* arm. Arms, a centre block
//!   and a white heading arrow along body +x; each rotor a disc coloured by its latest command
//!   (`attitude/rotor_command`) within `[0, rotor_max_rpm]`, blue (0) through green to amber (the
//!   max), red and 1.4 times larger when the command sits at the max bound or the mixer clamped it
//!   there, magenta and larger at the 0 bound, grey before the first command (under the
//!   watchdog's failsafe the speeds the plant applies decide instead); a white thrust
//!   arrow along the rotor's axis, `KT rpm^2` of the state's actual speed (the motor lag shows),
//!   [`HOVER_ARROW_M`] long at the true hover thrust per rotor (ground effect and rotor
//!   efficiency events are not in it). The reference position (`position/reference`, position
//!   references only) is a green sphere; the position loop's setpoint (`position/attitude_setpoint`:
//!   the attitude and vertical thrust it demands; with a direct attitude reference, that reference
//!   at hover thrust) a cyan arrow from the vehicle along the demanded thrust axis, [`SETPOINT_ARROW_M`] long at the true hover weight; the trail a yellow line
//!   through the positions of the last [`TRAIL_S`] s (10 points a second).
//! - **Single-axis model.** A beam of twice the true arm turning about the modelled axis at the
//!   origin (`base_link` carries the angle), a disc at each end where its input acts (grey: the
//!   model has no rotor speeds), and the reference angle as a translucent green beam.
//! - **The chapter 4.2 example plant** has a scalar state and no geometry: no scene, no frames.
//!
//! Every frame carries the whole scene (entities replaced by id, lifetime 0), so a viewer that
//! seeks shows it from the one update it reads back. Coordinates are sent to f32 precision: the
//! cleared low bits let a minute of frames compress to under 1 MB.

use std::any::Any;
use std::collections::VecDeque;

use foxglove::Encode;
use foxglove::schemas::{
    ArrowPrimitive, Color, CubePrimitive, CylinderPrimitive, Duration, FrameTransform, FrameTransforms, KeyValuePair,
    LinePrimitive, Point3, Pose, PoseInFrame, Quaternion, SceneEntity, SceneUpdate, SpherePrimitive, TextPrimitive,
    Timestamp, Vector3, line_primitive,
};
use rig_contract::catalogue::{Message, Topic};
use rig_contract::msg::{AttitudeSetpoint, PlantState, Reference, RotorCommand, state_flags};
use rig_contract::scenario::{Axis, PlantConfig, Scenario};
use rig_contract::topic;

/// `foxglove.FrameTransform`: world to `base_link`, one per frame.
pub const TF_TOPIC: &str = "/tf";
/// `foxglove.FrameTransforms`: the frames fixed on the vehicle, once at start.
pub const TF_STATIC_TOPIC: &str = "/tf_static";

/// Topics sent once that hold for the whole run: a live view latches them, so a client that
/// subscribes late still gets them (without `/tf_static`, no rotor frame resolves).
pub const LATCHED_TOPICS: &[&str] = &[TF_STATIC_TOPIC];
/// `foxglove.PoseInFrame`: the vehicle's pose in `world`, one per frame.
pub const POSE_TOPIC: &str = "/pose";
/// `foxglove.SceneUpdate`: the whole scene, one per frame.
pub const SCENE_TOPIC: &str = "/scene";
/// The fixed frame.
pub const WORLD_FRAME: &str = "world";
/// The vehicle's frame.
pub const VEHICLE_FRAME: &str = "base_link";
/// Sim time between frames: 50 Hz, under the 60 Hz viewers call high frequency.
pub const FRAME_PERIOD_NS: u64 = 20_000_000;
/// Length of a rotor's thrust arrow at the hover thrust per rotor, m.
pub const HOVER_ARROW_M: f64 = 0.3;
/// Length of the setpoint's thrust arrow at the vehicle's weight, m.
pub const SETPOINT_ARROW_M: f64 = 0.5;
/// How far back the trail reaches, s.
pub const TRAIL_S: u64 = 5;
/// Sim time between trail points: 10 per second keeps each frame small (the log's size budget).
const TRAIL_PERIOD_NS: u64 = 100_000_000;
const TRAIL_POINTS: usize = (TRAIL_S * 1_000_000_000 / TRAIL_PERIOD_NS) as usize;
/// A rotor disc's diameter, as a share of the arm (the thesis gives no propeller size).
const ROTOR_DIAMETER_PER_ARM: f64 = 1.0;
/// How much larger a rotor at a bound is drawn.
const AT_BOUND_SCALE: f64 = 1.4;

/// A message for the viewer, on the topic it is paired with.
#[derive(Debug, Clone, PartialEq)]
pub enum ViewerMessage {
    Transform(FrameTransform),
    Transforms(FrameTransforms),
    Pose(PoseInFrame),
    Scene(SceneUpdate),
}

impl ViewerMessage {
    /// Its schema (`foxglove.SceneUpdate`, protobuf with the descriptor set built in).
    pub fn schema(&self) -> Option<foxglove::Schema> {
        match self {
            Self::Transform(_) => FrameTransform::get_schema(),
            Self::Transforms(_) => FrameTransforms::get_schema(),
            Self::Pose(_) => PoseInFrame::get_schema(),
            Self::Scene(_) => SceneUpdate::get_schema(),
        }
    }

    /// Appends its protobuf encoding to `buf`.
    pub fn encode(&self, buf: &mut Vec<u8>) -> Result<(), <SceneUpdate as Encode>::Error> {
        match self {
            Self::Transform(m) => m.encode(buf),
            Self::Transforms(m) => m.encode(buf),
            Self::Pose(m) => m.encode(buf),
            Self::Scene(m) => m.encode(buf),
        }
    }
}

/// What the scenario's plant lets us draw.
#[derive(Debug, Clone, PartialEq)]
enum Body {
    Quadrotor(Airframe),
    SingleAxis {
        axis: Axis,
        arm_m: f64,
    },
    /// The example plant: nothing to draw.
    Nothing,
}

/// The true quadrotor's geometry and rotor bounds.
#[derive(Debug, Clone, PartialEq)]
struct Airframe {
    arm_m: f64,
    rotor_max_rpm: f64,
    thrust_coeff_n_per_rpm2: f64,
    /// True weight over four, N: the thrust of a rotor at hover.
    hover_thrust_per_rotor_n: f64,
    /// Whether `position/reference` carries a position to mark.
    position_reference: bool,
}

/// Where a rotor's command sits within its bounds.
#[derive(Debug, Clone, Copy, PartialEq)]
enum RotorLevel {
    NoCommand,
    /// Share of the way from the lower to the upper bound.
    InRange(f64),
    AtMin,
    AtMax,
}

/// Builds the 3D view from a run's messages (see the module docs).
#[derive(Debug, Clone)]
pub struct Scene {
    body: Body,
    /// What `base_link` shows before the first state: the scenario's initial `(position,
    /// attitude_wxyz)`.
    initial: ([f64; 3], [f64; 4]),
    next_frame_ns: u64,
    next_trail_ns: u64,
    trail: VecDeque<[f64; 3]>,
    command: Option<RotorCommand>,
    setpoint: Option<AttitudeSetpoint>,
    reference: Option<Reference>,
}

impl Scene {
    /// What the scenario's plant lets us draw (full quadrotor, the reduced plants).
    pub fn for_scenario(s: &Scenario) -> Scene {
        let (body, initial) = match &s.plant {
            PlantConfig::Quadrotor(q) => (
                Body::Quadrotor(Airframe {
                    arm_m: q.arm_m,
                    rotor_max_rpm: q.rotor_max_rpm,
                    thrust_coeff_n_per_rpm2: q.thrust_coeff_n_per_rpm2,
                    hover_thrust_per_rotor_n: q.mass_kg * q.gravity_m_s2 / 4.0,
                    position_reference: s.reference.is_position(),
                }),
                (q.initial.position_m, quaternion_zyx(q.initial.euler_rad)),
            ),
            PlantConfig::SingleAxis(p) => {
                let mut euler = [0.0; 3];
                euler[p.axis.index()] = p.initial_angle_rad;
                (Body::SingleAxis { axis: p.axis, arm_m: p.arm_m }, ([0.0; 3], quaternion_zyx(euler)))
            }
            PlantConfig::Example(_) => (Body::Nothing, ([0.0; 3], [1.0, 0.0, 0.0, 0.0])),
        };
        Scene {
            body,
            initial,
            next_frame_ns: 0,
            next_trail_ns: 0,
            trail: VecDeque::with_capacity(TRAIL_POINTS),
            command: None,
            setpoint: None,
            reference: None,
        }
    }

    /// Messages the viewer needs before any other (static frames, the frame tree), at `time_ns`.
    pub fn start(&mut self, time_ns: u64, out: &mut Vec<(&'static str, ViewerMessage)>) {
        if let Body::Quadrotor(Airframe { arm_m, .. }) = self.body {
            let transforms = (0..4)
                .map(|i| FrameTransform {
                    timestamp: Some(timestamp(time_ns)),
                    parent_frame_id: VEHICLE_FRAME.into(),
                    child_frame_id: rotor_frame(i),
                    translation: Some(vec3(rotor_offset(i, arm_m))),
                    rotation: Some(IDENTITY),
                })
                .collect();
            out.push((TF_STATIC_TOPIC, ViewerMessage::Transforms(FrameTransforms { transforms })));
        }
        if self.body != Body::Nothing {
            let (position, attitude) = self.initial;
            out.push((TF_TOPIC, ViewerMessage::Transform(vehicle_transform(position, attitude, time_ns))));
        }
    }

    /// Sees every rig message the log gets (in log order), `time_ns` = that message's log time
    /// (UTC ns, absolute); appends the viewer messages due now.
    pub fn observe<T: Message>(
        &mut self,
        topic: &Topic<T>,
        msg: &T,
        time_ns: u64,
        out: &mut Vec<(&'static str, ViewerMessage)>,
    ) {
        if self.body == Body::Nothing {
            return;
        }
        let any = msg as &dyn Any;
        if let Some(c) = any.downcast_ref::<RotorCommand>() {
            if topic.is(&topic::ROTOR_COMMAND) {
                self.command = Some(*c);
            }
        } else if let Some(sp) = any.downcast_ref::<AttitudeSetpoint>() {
            if topic.is(&topic::ATTITUDE_SETPOINT) {
                self.setpoint = Some(*sp);
            }
        } else if let Some(r) = any.downcast_ref::<Reference>() {
            if topic.is(&topic::REFERENCE) {
                self.reference = Some(*r);
            }
        } else if let Some(state) = any.downcast_ref::<PlantState>()
            && topic.is(&topic::PLANT_STATE)
        {
            self.state(state, time_ns, out);
        }
    }

    /// A true plant state: a frame when its slot of sim time has none yet.
    fn state(&mut self, s: &PlantState, time_ns: u64, out: &mut Vec<(&'static str, ViewerMessage)>) {
        let sim_ns = s.header.sim_time_ns;
        if sim_ns < self.next_frame_ns {
            return;
        }
        self.next_frame_ns = next_slot(sim_ns, FRAME_PERIOD_NS);
        if sim_ns >= self.next_trail_ns {
            self.next_trail_ns = next_slot(sim_ns, TRAIL_PERIOD_NS);
            if self.trail.len() == TRAIL_POINTS {
                self.trail.pop_front();
            }
            self.trail.push_back(s.position_m);
        }
        out.push((TF_TOPIC, ViewerMessage::Transform(vehicle_transform(s.position_m, s.attitude_wxyz, time_ns))));
        out.push((
            POSE_TOPIC,
            ViewerMessage::Pose(PoseInFrame {
                timestamp: Some(timestamp(time_ns)),
                frame_id: WORLD_FRAME.into(),
                pose: Some(pose(s.position_m, quaternion(s.attitude_wxyz))),
            }),
        ));
        let entities = match &self.body {
            Body::Quadrotor(airframe) => self.quadrotor(airframe, s, time_ns),
            Body::SingleAxis { axis, arm_m } => self.single_axis(*axis, *arm_m, time_ns),
            Body::Nothing => vec![],
        };
        out.push((SCENE_TOPIC, ViewerMessage::Scene(SceneUpdate { deletions: vec![], entities })));
    }

    fn quadrotor(&self, a: &Airframe, s: &PlantState, time_ns: u64) -> Vec<SceneEntity> {
        let arm_m = a.arm_m;
        let mut body = entity("vehicle", VEHICLE_FRAME, true, time_ns);
        body.lines.push(LinePrimitive {
            r#type: line_primitive::Type::LineList as i32,
            pose: Some(pose([0.0; 3], IDENTITY)),
            thickness: 0.1 * arm_m,
            scale_invariant: false,
            points: (0..4).flat_map(|i| [point([0.0; 3]), point(rotor_offset(i, arm_m))]).collect(),
            color: Some(BODY),
            ..Default::default()
        });
        body.cubes.push(CubePrimitive {
            pose: Some(pose([0.0; 3], IDENTITY)),
            size: Some(vec3([0.5 * arm_m, 0.5 * arm_m, 0.2 * arm_m])),
            color: Some(BODY),
        });
        body.arrows.push(arrow([0.0, 0.0, 0.1 * arm_m], IDENTITY, 0.8 * arm_m, 0.05 * arm_m, WHITE));
        let mut entities = vec![body];
        let hover_n = a.hover_thrust_per_rotor_n.max(f64::MIN_POSITIVE);
        let failsafe = s.flags & state_flags::FAILSAFE != 0;
        for i in 0..4 {
            let rpm = s.rotor_rpm[i];
            // Under the watchdog's failsafe the plant applies its own speeds, not the newest command.
            let level = if failsafe {
                speed_level(rpm, a.rotor_max_rpm)
            } else {
                self.command.map_or(RotorLevel::NoCommand, |c| rotor_level(&c, i, a.rotor_max_rpm))
            };
            let thrust_n = a.thrust_coeff_n_per_rpm2 * rpm * rpm;
            let mut rotor = entity(&format!("rotor_{}", i + 1), &rotor_frame(i), true, time_ns);
            rotor.cylinders.push(rotor_disc(arm_m, level));
            rotor.arrows.push(arrow(
                [0.0; 3],
                quaternion(X_TO_Z_WXYZ),
                HOVER_ARROW_M * thrust_n / hover_n,
                0.06 * arm_m,
                WHITE,
            ));
            rotor.texts.push(label(&(i + 1).to_string(), [0.0, 0.0, -0.25 * arm_m]));
            // The bound as a word (hovering shows it); the numbers are in the plots, and
            // per-frame numbers as text would not compress.
            let source = if failsafe { "failsafe" } else { "command" };
            rotor.metadata = vec![key_value(source, describe(level))];
            entities.push(rotor);
        }
        if a.position_reference
            && let Some(r) = &self.reference
        {
            let mut e = entity("reference", WORLD_FRAME, false, time_ns);
            e.spheres.push(SpherePrimitive {
                pose: Some(pose(r.position_m, IDENTITY)),
                size: Some(vec3([0.6 * arm_m; 3])),
                color: Some(REFERENCE),
            });
            entities.push(e);
        }
        if let Some(sp) = &self.setpoint {
            let [roll, pitch, _] = sp.euler_ref_rad;
            let collective_n = sp.thrust_vertical_n / (roll.cos() * pitch.cos()).max(0.5);
            let length = SETPOINT_ARROW_M * collective_n / (4.0 * hover_n);
            let orientation = multiply(quaternion_zyx(sp.euler_ref_rad), X_TO_Z_WXYZ);
            let mut e = entity("setpoint", WORLD_FRAME, false, time_ns);
            e.arrows.push(arrow(s.position_m, quaternion(orientation), length, 0.05 * arm_m, SETPOINT));
            entities.push(e);
        }
        let mut trail = entity("trail", WORLD_FRAME, false, time_ns);
        trail.lines.push(LinePrimitive {
            r#type: line_primitive::Type::LineStrip as i32,
            pose: Some(pose([0.0; 3], IDENTITY)),
            thickness: 2.0,
            scale_invariant: true,
            points: self.trail.iter().chain([&s.position_m]).map(|p| point(*p)).collect(),
            color: Some(TRAIL),
            ..Default::default()
        });
        entities.push(trail);
        entities
    }

    fn single_axis(&self, axis: Axis, arm_m: f64, time_ns: u64) -> Vec<SceneEntity> {
        let mut body = entity("vehicle", VEHICLE_FRAME, true, time_ns);
        beam(&mut body, axis, arm_m, [1.0, 0.0, 0.0, 0.0], BODY);
        let mut entities = vec![body];
        if let Some(r) = &self.reference {
            let mut euler = [0.0; 3];
            euler[axis.index()] = r.euler_rad[axis.index()];
            let mut e = entity("reference", WORLD_FRAME, false, time_ns);
            beam(&mut e, axis, arm_m, quaternion_zyx(euler), REFERENCE);
            entities.push(e);
        }
        entities
    }
}

const IDENTITY: Quaternion = Quaternion { x: 0.0, y: 0.0, z: 0.0, w: 1.0 };
/// Turns an arrow (which points along +x) to point along +z: -90 degrees about y, `[w, x, y, z]`.
const X_TO_Z_WXYZ: [f64; 4] = [std::f64::consts::FRAC_1_SQRT_2, 0.0, -std::f64::consts::FRAC_1_SQRT_2, 0.0];

const BODY: Color = Color { r: 0.35, g: 0.35, b: 0.38, a: 1.0 };
const WHITE: Color = Color { r: 0.95, g: 0.95, b: 0.95, a: 0.9 };
const NO_COMMAND: Color = Color { r: 0.6, g: 0.6, b: 0.6, a: 0.8 };
const LOW: Color = Color { r: 0.15, g: 0.35, b: 1.0, a: 0.85 };
const MID: Color = Color { r: 0.1, g: 0.8, b: 0.3, a: 0.85 };
const HIGH: Color = Color { r: 1.0, g: 0.75, b: 0.0, a: 0.85 };
/// A rotor at its upper bound.
const AT_MAX: Color = Color { r: 1.0, g: 0.0, b: 0.0, a: 1.0 };
/// A rotor at its lower bound (0 RPM).
const AT_MIN: Color = Color { r: 0.85, g: 0.0, b: 0.85, a: 1.0 };
const REFERENCE: Color = Color { r: 0.1, g: 0.9, b: 0.2, a: 0.5 };
const SETPOINT: Color = Color { r: 0.0, g: 0.8, b: 1.0, a: 0.8 };
const TRAIL: Color = Color { r: 1.0, g: 0.85, b: 0.2, a: 0.8 };

/// The start of the first slot of `period_ns` after the one holding `t_ns`.
fn next_slot(t_ns: u64, period_ns: u64) -> u64 {
    (t_ns / period_ns).saturating_add(1).saturating_mul(period_ns)
}

/// Rotor `i` (0-based; rotor i + 1 of eq 2.24) on `base_link`: 1 front-left, 2 rear-right,
/// 3 front-right, 4 rear-left, each `arm_m` from body x and from body y.
fn rotor_offset(i: usize, arm_m: f64) -> [f64; 3] {
    const SIGNS: [[f64; 2]; 4] = [[1.0, 1.0], [-1.0, -1.0], [1.0, -1.0], [-1.0, 1.0]];
    [SIGNS[i][0] * arm_m, SIGNS[i][1] * arm_m, 0.0]
}

/// The frame of rotor `i` (0-based): `rotor_1` .. `rotor_4`.
pub fn rotor_frame(i: usize) -> String {
    format!("rotor_{}", i + 1)
}

/// Where rotor `i`'s command sits: at a bound when the mixer clamped it or it lies on one.
fn rotor_level(c: &RotorCommand, i: usize, max_rpm: f64) -> RotorLevel {
    let clamped = c.saturated_mask & (1 << i) != 0;
    match speed_level(c.rotor_rpm[i], max_rpm) {
        RotorLevel::InRange(_) if clamped && c.rotor_rpm_unclamped[i] > max_rpm => RotorLevel::AtMax,
        RotorLevel::InRange(_) if clamped => RotorLevel::AtMin,
        level => level,
    }
}

/// Where a rotor speed sits within `[0, max_rpm]`.
fn speed_level(rpm: f64, max_rpm: f64) -> RotorLevel {
    if rpm >= max_rpm {
        RotorLevel::AtMax
    } else if rpm <= 0.0 {
        RotorLevel::AtMin
    } else {
        RotorLevel::InRange(rpm / max_rpm)
    }
}

/// What a rotor's metadata says of its command.
fn describe(level: RotorLevel) -> String {
    match level {
        RotorLevel::NoCommand => "none yet",
        RotorLevel::InRange(_) => "within its bounds",
        RotorLevel::AtMax => "at the max bound",
        RotorLevel::AtMin => "at the 0 bound",
    }
    .into()
}

fn rotor_disc(arm_m: f64, level: RotorLevel) -> CylinderPrimitive {
    let (color, scale) = match level {
        RotorLevel::NoCommand => (NO_COMMAND, 1.0),
        RotorLevel::InRange(f) => (ramp(f), 1.0),
        RotorLevel::AtMin => (AT_MIN, AT_BOUND_SCALE),
        RotorLevel::AtMax => (AT_MAX, AT_BOUND_SCALE),
    };
    let d = ROTOR_DIAMETER_PER_ARM * arm_m * scale;
    CylinderPrimitive {
        pose: Some(pose([0.0; 3], IDENTITY)),
        size: Some(vec3([d, d, 0.08 * arm_m * scale])),
        bottom_scale: 1.0,
        top_scale: 1.0,
        color: Some(color),
    }
}

/// Blue at 0, green at half, amber at 1.
fn ramp(f: f64) -> Color {
    let f = if f.is_finite() { f.clamp(0.0, 1.0) } else { 0.0 };
    let (a, b, t) = if f < 0.5 { (LOW, MID, 2.0 * f) } else { (MID, HIGH, 2.0 * f - 1.0) };
    let mix = |x: f64, y: f64| x + (y - x) * t;
    Color { r: mix(a.r, b.r), g: mix(a.g, b.g), b: mix(a.b, b.b), a: mix(a.a, b.a) }
}

/// The single-axis body: a beam across the turning axis with a disc at each end, turned by
/// `turn_wxyz` about the origin of its frame.
fn beam(e: &mut SceneEntity, axis: Axis, arm_m: f64, turn_wxyz: [f64; 4], color: Color) {
    let (size, end) = match axis {
        Axis::Roll => ([0.1 * arm_m, 2.0 * arm_m, 0.1 * arm_m], [0.0, arm_m, 0.0]),
        Axis::Pitch | Axis::Yaw => ([2.0 * arm_m, 0.1 * arm_m, 0.1 * arm_m], [arm_m, 0.0, 0.0]),
    };
    let turn = quaternion(turn_wxyz);
    e.cubes.push(CubePrimitive { pose: Some(pose([0.0; 3], turn)), size: Some(vec3(size)), color: Some(color) });
    for side in [1.0, -1.0] {
        e.cylinders.push(CylinderPrimitive {
            pose: Some(pose(rotate(turn_wxyz, end.map(|v| side * v)), turn)),
            size: Some(vec3([arm_m, arm_m, 0.08 * arm_m])),
            bottom_scale: 1.0,
            top_scale: 1.0,
            color: Some(color),
        });
    }
}

fn entity(id: &str, frame_id: &str, frame_locked: bool, time_ns: u64) -> SceneEntity {
    SceneEntity {
        timestamp: Some(timestamp(time_ns)),
        frame_id: frame_id.into(),
        id: id.into(),
        // Every frame replaces every entity by id: nothing needs to expire on its own.
        lifetime: Some(Duration::new(0, 0)),
        frame_locked,
        ..Default::default()
    }
}

/// An arrow from `tail` along `orientation`'s x axis, `length` long (head included).
fn arrow(tail: [f64; 3], orientation: Quaternion, length: f64, diameter: f64, color: Color) -> ArrowPrimitive {
    let length = if length.is_finite() { length.max(0.0) } else { 0.0 };
    let head_length = (0.25 * length).min(3.0 * diameter);
    ArrowPrimitive {
        pose: Some(pose(tail, orientation)),
        shaft_length: shown(length - head_length),
        shaft_diameter: diameter,
        head_length: shown(head_length),
        head_diameter: 2.0 * diameter,
        color: Some(color),
    }
}

fn label(text: &str, at: [f64; 3]) -> TextPrimitive {
    TextPrimitive {
        pose: Some(pose(at, IDENTITY)),
        billboard: true,
        font_size: 14.0,
        scale_invariant: true,
        color: Some(WHITE),
        text: text.into(),
    }
}

fn key_value(key: &str, value: String) -> KeyValuePair {
    KeyValuePair { key: key.into(), value }
}

fn vehicle_transform(position: [f64; 3], attitude_wxyz: [f64; 4], time_ns: u64) -> FrameTransform {
    FrameTransform {
        timestamp: Some(timestamp(time_ns)),
        parent_frame_id: WORLD_FRAME.into(),
        child_frame_id: VEHICLE_FRAME.into(),
        translation: Some(vec3(position)),
        rotation: Some(quaternion(attitude_wxyz)),
    }
}

/// A UTC time in ns as a Foxglove timestamp (saturating after 2106).
fn timestamp(ns: u64) -> Timestamp {
    let sec = u32::try_from(ns / 1_000_000_000).unwrap_or(u32::MAX);
    Timestamp::new(sec, (ns % 1_000_000_000) as u32)
}

/// A coordinate as the view shows it: to f32 precision (a micrometre at 10 m). The cleared low
/// bits compress, and the full-rate topics keep every bit for the plots.
fn shown(v: f64) -> f64 {
    v as f32 as f64
}

fn vec3([x, y, z]: [f64; 3]) -> Vector3 {
    Vector3 { x: shown(x), y: shown(y), z: shown(z) }
}

fn point([x, y, z]: [f64; 3]) -> Point3 {
    Point3 { x: shown(x), y: shown(y), z: shown(z) }
}

fn pose(position: [f64; 3], orientation: Quaternion) -> Pose {
    Pose { position: Some(vec3(position)), orientation: Some(orientation) }
}

/// The rig's `[w, x, y, z]` as Foxglove's quaternion.
fn quaternion([w, x, y, z]: [f64; 4]) -> Quaternion {
    Quaternion { x: shown(x), y: shown(y), z: shown(z), w: shown(w) }
}

/// ZYX Euler angles `[roll, pitch, yaw]` as `[w, x, y, z]`: `Rz(yaw) Ry(pitch) Rx(roll)`.
fn quaternion_zyx([roll, pitch, yaw]: [f64; 3]) -> [f64; 4] {
    let (sr, cr) = (0.5 * roll).sin_cos();
    let (sp, cp) = (0.5 * pitch).sin_cos();
    let (sy, cy) = (0.5 * yaw).sin_cos();
    [cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy]
}

/// `v` turned by the unit quaternion `q` (`[w, x, y, z]`).
fn rotate(q: [f64; 4], [x, y, z]: [f64; 3]) -> [f64; 3] {
    let [w, qx, qy, qz] = q;
    let conjugate = [w, -qx, -qy, -qz];
    let [_, rx, ry, rz] = multiply(multiply(q, [0.0, x, y, z]), conjugate);
    [rx, ry, rz]
}

/// The Hamilton product `a b` of `[w, x, y, z]` quaternions (`b` applied first).
fn multiply([aw, ax, ay, az]: [f64; 4], [bw, bx, by, bz]: [f64; 4]) -> [f64; 4] {
    [
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ]
}

#[cfg(test)]
mod tests {
    use super::*;
    use foxglove::Decode;
    use rig_contract::msg::Header;

    const T0_NS: u64 = 1_700_000_000_000_000_000;

    fn scenario(file: &str) -> Scenario {
        let path = std::path::PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios")).join(file);
        Scenario::load(&path).unwrap()
    }

    fn quadrotor(arm_m: f64) -> Scenario {
        let mut s = scenario("default.toml");
        let PlantConfig::Quadrotor(q) = &mut s.plant else { panic!("default.toml flies the quadrotor") };
        q.arm_m = arm_m;
        s
    }

    fn state(sim_time_ns: u64, rotor_rpm: [f64; 4]) -> PlantState {
        PlantState {
            header: Header { seq: sim_time_ns / 1_000_000, sim_time_ns, mono_time_ns: 0 },
            position_m: [0.0, 0.0, 10.0],
            attitude_wxyz: [1.0, 0.0, 0.0, 0.0],
            rotor_rpm,
            ..Default::default()
        }
    }

    fn scene_of<'a>(out: &'a [(&'static str, ViewerMessage)]) -> &'a SceneUpdate {
        out.iter()
            .find_map(|(t, m)| match m {
                ViewerMessage::Scene(u) if *t == SCENE_TOPIC => Some(u),
                _ => None,
            })
            .expect("a scene update")
    }

    fn entity_named<'a>(u: &'a SceneUpdate, id: &str) -> &'a SceneEntity {
        u.entities.iter().find(|e| e.id == id).unwrap_or_else(|| panic!("no entity {id}"))
    }

    fn v3(v: Option<Vector3>) -> [f64; 3] {
        let v = v.unwrap();
        [v.x, v.y, v.z]
    }

    /// The direction a Foxglove arrow with this pose points in.
    fn arrow_direction(p: &Pose) -> [f64; 3] {
        let q = p.orientation.unwrap();
        rotate([q.w, q.x, q.y, q.z], [1.0, 0.0, 0.0])
    }

    fn close(a: [f64; 3], b: [f64; 3]) -> bool {
        a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-6)
    }

    fn hover_rpm(s: &Scenario) -> f64 {
        let PlantConfig::Quadrotor(q) = &s.plant else { unreachable!() };
        (q.mass_kg * q.gravity_m_s2 / 4.0 / q.thrust_coeff_n_per_rpm2).sqrt()
    }

    #[test]
    fn rotors_sit_in_the_x_frame_at_the_true_arm() {
        for arm in [0.2, 0.3] {
            let mut scene = Scene::for_scenario(&quadrotor(arm));
            let mut out = vec![];
            scene.start(T0_NS, &mut out);
            let ViewerMessage::Transforms(statics) = &out[0].1 else { panic!("start begins with the static frames") };
            assert_eq!(out[0].0, TF_STATIC_TOPIC);
            // Eq 2.24's numbering: 1 front-left, 2 rear-right, 3 front-right, 4 rear-left.
            let expected = [[arm, arm, 0.0], [-arm, -arm, 0.0], [arm, -arm, 0.0], [-arm, arm, 0.0]];
            assert_eq!(statics.transforms.len(), 4);
            for (i, t) in statics.transforms.iter().enumerate() {
                assert_eq!(
                    (t.parent_frame_id.as_str(), t.child_frame_id.clone()),
                    (VEHICLE_FRAME, format!("rotor_{}", i + 1))
                );
                assert!(close(v3(t.translation), expected[i]), "rotor {} at {:?}", i + 1, t.translation);
            }
            out.clear();
            scene.observe(&topic::PLANT_STATE, &state(0, [0.0; 4]), T0_NS, &mut out);
            let update = scene_of(&out);
            let arms = &entity_named(update, "vehicle").lines[0].points;
            let tips: Vec<[f64; 3]> = arms.iter().skip(1).step_by(2).map(|p| [p.x, p.y, p.z]).collect();
            assert!(tips.iter().zip(expected).all(|(a, b)| close(*a, b)), "arms end at {tips:?}");
            for i in 0..4 {
                let rotor = entity_named(update, &format!("rotor_{}", i + 1));
                assert_eq!(rotor.frame_id, format!("rotor_{}", i + 1));
                assert!(rotor.frame_locked);
                assert!((v3(rotor.cylinders[0].size)[0] - arm).abs() < 1e-6, "the disc scales with the arm");
            }
        }
    }

    #[test]
    fn rotor_colours_follow_saturation() {
        let s = quadrotor(0.25);
        let PlantConfig::Quadrotor(q) = &s.plant else { unreachable!() };
        let max = q.rotor_max_rpm;
        let mut scene = Scene::for_scenario(&s);
        let mut out = vec![];
        scene.observe(&topic::PLANT_STATE, &state(0, [5000.0; 4]), T0_NS, &mut out);
        let before = entity_named(scene_of(&out), "rotor_1").cylinders[0];
        assert_eq!(before.color, Some(NO_COMMAND), "no command yet: neutral");
        let command = RotorCommand {
            // Rotor 1 asked past the max and clamped; rotor 2 exactly at the max; rotor 3 in
            // range; rotor 4 asked below 0 and clamped.
            rotor_rpm_unclamped: [max + 800.0, max, 0.5 * max, -300.0],
            rotor_rpm: [max, max, 0.5 * max, 0.0],
            saturated_mask: 0b1001,
            ..Default::default()
        };
        scene.observe(&topic::ROTOR_COMMAND, &command, T0_NS, &mut out);
        out.clear();
        scene.observe(&topic::PLANT_STATE, &state(FRAME_PERIOD_NS, [5000.0; 4]), T0_NS + FRAME_PERIOD_NS, &mut out);
        let update = scene_of(&out);
        let disc = |i: usize| entity_named(update, &format!("rotor_{i}")).cylinders[0];
        let in_range = disc(3);
        assert_eq!(disc(1).color, Some(AT_MAX));
        assert_eq!(disc(2).color, Some(AT_MAX), "a command on the bound is at the bound");
        assert_eq!(disc(4).color, Some(AT_MIN));
        assert!(![Some(AT_MAX), Some(AT_MIN), Some(NO_COMMAND)].contains(&in_range.color));
        for i in [1, 2, 4] {
            assert!(v3(disc(i).size)[0] > 1.3 * v3(in_range.size)[0], "rotor {i} at a bound is drawn larger");
        }
        assert!(entity_named(update, "rotor_1").metadata.iter().any(|kv| kv.value == "at the max bound"));

        // Under the failsafe the speeds the plant applies decide, not the held command.
        let mut held = state(2 * FRAME_PERIOD_NS, [max, 0.5 * max, 0.5 * max, 0.5 * max]);
        held.flags = state_flags::FAILSAFE;
        out.clear();
        scene.observe(&topic::PLANT_STATE, &held, T0_NS + 2 * FRAME_PERIOD_NS, &mut out);
        let update = scene_of(&out);
        let rotor = |i: usize| entity_named(update, &format!("rotor_{i}"));
        assert_eq!(rotor(1).cylinders[0].color, Some(AT_MAX));
        assert!(![Some(AT_MAX), Some(AT_MIN)].contains(&rotor(2).cylinders[0].color));
        assert!(![Some(AT_MAX), Some(AT_MIN)].contains(&rotor(4).cylinders[0].color));
        assert_eq!(rotor(4).metadata[0].key, "failsafe");
    }

    #[test]
    fn thrust_arrows_are_proportional_to_the_actual_rotor_thrust() {
        let s = quadrotor(0.25);
        let hover = hover_rpm(&s);
        let mut scene = Scene::for_scenario(&s);
        let mut out = vec![];
        // Rotor 2 at twice the hover thrust, rotor 3 stopped.
        scene.observe(&topic::PLANT_STATE, &state(0, [hover, hover * 2f64.sqrt(), 0.0, hover]), T0_NS, &mut out);
        let update = scene_of(&out);
        let arrow = |i: usize| entity_named(update, &format!("rotor_{i}")).arrows[0];
        let length = |a: ArrowPrimitive| a.shaft_length + a.head_length;
        assert!((length(arrow(1)) - HOVER_ARROW_M).abs() < 1e-6);
        assert!((length(arrow(2)) - 2.0 * HOVER_ARROW_M).abs() < 1e-6);
        assert_eq!(length(arrow(3)), 0.0);
        assert!(close(arrow_direction(&arrow(1).pose.unwrap()), [0.0, 0.0, 1.0]), "thrust points along body +z");
    }

    #[test]
    fn the_reference_setpoint_and_trail_are_drawn_in_the_world() {
        let s = quadrotor(0.25);
        let mut scene = Scene::for_scenario(&s);
        let mut out = vec![];
        let reference = Reference { position_m: [0.5, 0.0, 10.0], ..Default::default() };
        let pitch = 0.2_f64;
        let PlantConfig::Quadrotor(q) = &s.plant else { unreachable!() };
        let weight_n = q.mass_kg * q.gravity_m_s2;
        let setpoint =
            AttitudeSetpoint { euler_ref_rad: [0.0, pitch, 0.0], thrust_vertical_n: weight_n, ..Default::default() };
        scene.observe(&topic::REFERENCE, &reference, T0_NS, &mut out);
        scene.observe(&topic::ATTITUDE_SETPOINT, &setpoint, T0_NS, &mut out);
        assert!(out.is_empty(), "only a plant state makes a frame");
        for ms in 0..6000u64 {
            let mut st = state(ms * 1_000_000, [0.0; 4]);
            st.position_m = [0.001 * ms as f64, 0.0, 10.0];
            scene.observe(&topic::PLANT_STATE, &st, T0_NS + ms * 1_000_000, &mut out);
        }
        let update = &out
            .iter()
            .rev()
            .find_map(|(_, m)| if let ViewerMessage::Scene(u) = m { Some(u.clone()) } else { None })
            .unwrap();
        let sphere = entity_named(update, "reference");
        assert_eq!(sphere.frame_id, WORLD_FRAME);
        assert!(close(v3(sphere.spheres[0].pose.unwrap().position), [0.5, 0.0, 10.0]));
        let sp = entity_named(update, "setpoint").arrows[0];
        // Positive pitch tilts thrust toward +x (decision 0002).
        assert!(close(arrow_direction(&sp.pose.unwrap()), [pitch.sin(), 0.0, pitch.cos()]));
        assert!((sp.shaft_length + sp.head_length - SETPOINT_ARROW_M / pitch.cos()).abs() < 1e-6);
        assert!(close(v3(sp.pose.unwrap().position), [5.98, 0.0, 10.0]), "from the vehicle's newest frame");
        let trail = &entity_named(update, "trail").lines[0].points;
        assert_eq!(trail.len(), TRAIL_POINTS + 1, "bounded: the last {TRAIL_S} s and the vehicle");
        assert!((trail[0].x - 1.0).abs() < 1e-6 && (trail[TRAIL_POINTS].x - 5.98).abs() < 1e-6);
    }

    #[test]
    fn frames_come_at_a_viewer_rate_decided_on_sim_time() {
        let mut scene = Scene::for_scenario(&quadrotor(0.25));
        let mut per_second = [0u32; 10];
        let mut out = vec![];
        for ms in 0..10_000u64 {
            out.clear();
            scene.observe(&topic::PLANT_STATE, &state(ms * 1_000_000, [4000.0; 4]), T0_NS + ms * 1_000_000, &mut out);
            // The estimate never makes a frame of its own.
            scene.observe(&topic::ESTIMATED_STATE, &state(ms * 1_000_000 + 1, [0.0; 4]), T0_NS, &mut out);
            let topics: Vec<&str> = out.iter().map(|(t, _)| *t).collect();
            assert!(topics.is_empty() || topics == [TF_TOPIC, POSE_TOPIC, SCENE_TOPIC], "{topics:?}");
            per_second[(ms / 1000) as usize] += u32::from(!topics.is_empty());
        }
        assert!(per_second.iter().all(|n| (21..=60).contains(n)), "frames per second of sim time: {per_second:?}");
    }

    #[test]
    fn a_minute_of_frames_is_a_small_share_of_the_logs_size_budget() {
        let mut scene = Scene::for_scenario(&quadrotor(0.25));
        let mut out = vec![];
        scene.start(T0_NS, &mut out);
        let (mut raw, mut log) = (0, Vec::new());
        // Every float varies in every digit, as a flight's do, so compression finds only the
        // repeated structure.
        let noise = |ms: u64, k: f64| (ms as f64 * 0.7391 + k).sin();
        for ms in 0..60_000u64 {
            let t = T0_NS + ms * 1_000_000;
            let rpm: [f64; 4] = std::array::from_fn(|i| 5000.0 + 2000.0 * noise(ms, i as f64));
            if ms % 10 == 0 {
                let reference = Reference { position_m: [noise(ms, 9.0), 0.0, 10.0], ..Default::default() };
                let euler_ref_rad = [0.1 * noise(ms, 5.0), 0.1 * noise(ms, 6.0), 0.0];
                let setpoint = AttitudeSetpoint { euler_ref_rad, thrust_vertical_n: 14.7, ..Default::default() };
                scene.observe(&topic::REFERENCE, &reference, t, &mut out);
                scene.observe(&topic::ATTITUDE_SETPOINT, &setpoint, t, &mut out);
            }
            scene.observe(&topic::ROTOR_COMMAND, &RotorCommand { rotor_rpm: rpm, ..Default::default() }, t, &mut out);
            let mut st = state(ms * 1_000_000, rpm);
            st.position_m = [noise(ms, 1.0), noise(ms, 2.0), 10.0 + noise(ms, 3.0)];
            st.attitude_wxyz = quaternion_zyx([0.1 * noise(ms, 4.0), 0.1 * noise(ms, 5.0), noise(ms, 6.0)]);
            scene.observe(&topic::PLANT_STATE, &st, t, &mut out);
            for (_, m) in out.drain(..) {
                let before = log.len();
                m.encode(&mut log).unwrap();
                raw += log.len() - before;
            }
        }
        // The log writes zstd chunks of 1 MiB; a realtime log's budget is 15 MiB per minute of
        // flight (issue 14): the view takes at most a fifteenth of it.
        let compressed: usize = log.chunks(1 << 20).map(|c| zstd::encode_all(c, 0).unwrap().len()).sum();
        println!("the 3D view, one minute of flight: {raw} bytes, {compressed} in zstd chunks");
        assert!(compressed < 1 << 20, "{compressed} bytes per minute");
    }

    #[test]
    fn start_gives_the_frame_tree_and_every_message_encodes() {
        let s = quadrotor(0.25);
        let mut scene = Scene::for_scenario(&s);
        let mut out = vec![];
        scene.start(T0_NS, &mut out);
        let ViewerMessage::Transform(tf) = &out[1].1 else { panic!("start gives base_link's transform") };
        assert_eq!(
            (out[1].0, tf.parent_frame_id.as_str(), tf.child_frame_id.as_str()),
            (TF_TOPIC, WORLD_FRAME, VEHICLE_FRAME)
        );
        assert!(close(v3(tf.translation), [0.0, 0.0, 10.0]), "at the scenario's initial position");
        assert_eq!(tf.timestamp.unwrap().total_nanos(), T0_NS);
        scene.observe(&topic::REFERENCE, &Reference::default(), T0_NS, &mut out);
        scene.observe(&topic::ATTITUDE_SETPOINT, &AttitudeSetpoint::default(), T0_NS, &mut out);
        scene.observe(&topic::ROTOR_COMMAND, &RotorCommand::default(), T0_NS, &mut out);
        scene.observe(&topic::PLANT_STATE, &state(0, [4000.0; 4]), T0_NS, &mut out);
        assert_eq!(out.len(), 5);
        for (topic, m) in &out {
            let mut buf = Vec::new();
            m.encode(&mut buf).unwrap();
            assert!(!buf.is_empty(), "{topic} encodes to nothing");
            let back = match m {
                ViewerMessage::Transform(_) => ViewerMessage::Transform(FrameTransform::decode(&buf[..]).unwrap()),
                ViewerMessage::Transforms(_) => ViewerMessage::Transforms(FrameTransforms::decode(&buf[..]).unwrap()),
                ViewerMessage::Pose(_) => ViewerMessage::Pose(PoseInFrame::decode(&buf[..]).unwrap()),
                ViewerMessage::Scene(_) => ViewerMessage::Scene(SceneUpdate::decode(&buf[..]).unwrap()),
            };
            assert_eq!(&back, m, "{topic} round-trips");
            let schema = m.schema().unwrap();
            assert_eq!(schema.encoding, "protobuf");
            assert!(schema.name.starts_with("foxglove."));
        }
    }

    #[test]
    fn the_single_axis_model_is_a_turning_beam_and_the_example_plant_has_no_scene() {
        let s = scenario("ch4-sign-exact.toml");
        let mut scene = Scene::for_scenario(&s);
        let mut out = vec![];
        scene.start(T0_NS, &mut out);
        assert_eq!(out.iter().map(|(t, _)| *t).collect::<Vec<_>>(), [TF_TOPIC], "no rotor frames to fix");
        let reference = Reference { euler_rad: [0.0, 0.1, 0.0], ..Default::default() };
        scene.observe(&topic::REFERENCE, &reference, T0_NS, &mut out);
        let half = 0.05_f64;
        let st = PlantState { attitude_wxyz: [half.cos(), 0.0, half.sin(), 0.0], ..state(0, [0.0; 4]) };
        scene.observe(&topic::PLANT_STATE, &st, T0_NS, &mut out);
        let update = scene_of(&out);
        let beam = entity_named(update, "vehicle");
        assert_eq!(beam.frame_id, VEHICLE_FRAME);
        assert!((v3(beam.cubes[0].size)[0] - 0.5).abs() < 1e-6, "twice the true arm along x for pitch");
        let ghost = entity_named(update, "reference");
        let end = v3(ghost.cylinders[0].pose.unwrap().position);
        // Pitching by 0.1 rad turns +x toward -z (right-handed about y).
        assert!(close(end, [0.25 * 0.1f64.cos(), 0.0, -0.25 * 0.1f64.sin()]), "{end:?}");

        let mut example = Scene::for_scenario(&scenario("example-table-4.1-pid.toml"));
        let mut out = vec![];
        example.start(T0_NS, &mut out);
        example.observe(&topic::PLANT_STATE, &state(0, [0.0; 4]), T0_NS, &mut out);
        assert!(out.is_empty());
    }
}
