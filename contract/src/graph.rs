//! The run's graph, declared once: its nodes (the processes of a run), each with the topics it
//! reads and writes (catalogue topics, with their message types), its period and where it runs.
//! What is derived from it instead of listed by hand: the topics a bridge carries to and from a
//! remote role, the order processes start and stop in, and the check that every topic a node
//! writes is one the catalogue lets that role publish. It is built for one scenario, because the
//! scenario decides the shape: a position loop or the attitude loop's direct reference, sensors
//! that feed the loops the estimate, lockstep's release topics, external and remote loops.

use crate::catalogue::{Message, Topic, loop_state, topic};
use crate::msg::Role;
use crate::scenario::{ExternalRole, RunMode, Scenario};

/// One typed edge of the graph: a topic and the message type on it.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord)]
pub struct Edge {
    /// The topic's name (`plant/state`, `timing/attitude-ctl`).
    pub topic: String,
    /// The message type's name (`rig::PlantState`).
    pub type_name: &'static str,
}

impl Edge {
    pub fn of<T: Message>(t: &Topic<T>) -> Self {
        Self { topic: t.name(), type_name: T::TYPE_NAME }
    }
}

/// Where a node's code runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Placement {
    /// A process the launcher starts from this build (`rig plant`, ...).
    Rig,
    /// A command the user gave (`[external.<loop>]`): the launcher starts it and waits for it.
    External,
    /// Another host (`rig run --remote`, `rig join` there), reached through the bridge.
    Remote,
}

/// A process of the run.
#[derive(Debug, Clone, PartialEq)]
pub struct Node {
    pub role: Role,
    /// Its release period (ns): the plant's step grid for the plant, each loop's own period;
    /// `None` for a process that runs on what arrives (recorder, bridge, launcher).
    pub period_ns: Option<u64>,
    pub placement: Placement,
    pub reads: Vec<Edge>,
    pub writes: Vec<Edge>,
}

/// Direction of a bridged topic.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Direction {
    /// From the simulator host to the remote role.
    ToRemote,
    /// From the remote role to the simulator host.
    FromRemote,
}

/// The nodes of one run.
#[derive(Debug, Clone, PartialEq)]
pub struct Graph {
    pub nodes: Vec<Node>,
}

/// What every process of a run reads and writes whatever its job: the launcher's control, and
/// its readiness, events, timing and machine statistics.
fn plumbing(role: Role) -> (Vec<Edge>, Vec<Edge>) {
    let reads = vec![Edge::of(&topic::CONTROL)];
    let writes = vec![
        Edge::of(&topic::READY),
        Edge::of(&topic::EVENTS),
        Edge::of(&topic::TIMING.of(role)),
        Edge::of(&topic::STATS.of(role)),
    ];
    (reads, writes)
}

impl Graph {
    /// The graph of `s` flown by the rig (`rig run`), with `remote` the role another host runs.
    pub fn of(s: &Scenario, remote: Option<Role>) -> Self {
        let t = s.timing();
        let lockstep = s.rig.mode == RunMode::Lockstep;
        let state = loop_state(s);
        let position_loop = t.position_period_ns.is_some();
        let placement = |role: Role, external: ExternalRole| {
            if remote == Some(role) {
                Placement::Remote
            } else if s.external.as_ref().is_some_and(|e| e.get(external).is_some()) {
                Placement::External
            } else {
                Placement::Rig
            }
        };
        let mut nodes = vec![];

        let (mut reads, mut writes) = plumbing(Role::Plant);
        reads.extend([Edge::of(&topic::ROTOR_COMMAND), Edge::of(&topic::REFERENCE)]);
        writes.extend([Edge::of(&topic::PLANT_STATE), Edge::of(&topic::PLANT_ACTUATION)]);
        if s.sensors.is_some() {
            writes.extend([Edge::of(&topic::ESTIMATED_STATE), Edge::of(&topic::IMU), Edge::of(&topic::POSITION_FIX)]);
        }
        if s.battery.is_some() {
            writes.push(Edge::of(&topic::BATTERY));
        }
        if lockstep {
            reads.push(Edge::of(&topic::STEP_ACK));
            writes.push(Edge::of(&topic::ATTITUDE_RELEASE));
            if position_loop {
                writes.push(Edge::of(&topic::POSITION_RELEASE));
            }
        }
        nodes.push(Node {
            role: Role::Plant,
            period_ns: Some(t.plant_period_ns),
            placement: Placement::Rig,
            reads,
            writes,
        });

        if let Some(period) = t.position_period_ns {
            let (mut reads, mut writes) = plumbing(Role::Position);
            reads.push(Edge::of(&state));
            if lockstep {
                reads.push(Edge::of(&topic::POSITION_RELEASE));
            }
            writes.extend([
                Edge::of(&topic::ATTITUDE_SETPOINT),
                Edge::of(&topic::POSITION_INTERNALS),
                Edge::of(&topic::REFERENCE),
            ]);
            let placement = placement(Role::Position, ExternalRole::Position);
            nodes.push(Node { role: Role::Position, period_ns: Some(period), placement, reads, writes });
        }

        let (mut reads, mut writes) = plumbing(Role::Attitude);
        reads.push(Edge::of(&state));
        if position_loop {
            reads.push(Edge::of(&topic::ATTITUDE_SETPOINT));
        } else {
            // No position loop: the attitude loop flies the reference itself and says so.
            writes.extend([Edge::of(&topic::ATTITUDE_SETPOINT), Edge::of(&topic::REFERENCE)]);
        }
        if s.battery.is_some() {
            // A flight controller's battery telemetry (thrust compensation, a low-battery
            // failsafe): bridged to a remote loop; the rig's own laws do not read it.
            reads.push(Edge::of(&topic::BATTERY));
        }
        if lockstep {
            reads.push(Edge::of(&topic::ATTITUDE_RELEASE));
        }
        writes.extend([Edge::of(&topic::ROTOR_COMMAND), Edge::of(&topic::ATTITUDE_INTERNALS)]);
        let placement = placement(Role::Attitude, ExternalRole::Attitude);
        nodes.push(Node { role: Role::Attitude, period_ns: Some(t.attitude_period_ns), placement, reads, writes });

        if remote.is_some() {
            // The bridge carries a remote role's edges; the heartbeat's clock estimate is its own.
            let writes = vec![Edge::of(&topic::CLOCK_OFFSET), Edge::of(&topic::EVENTS)];
            nodes.push(Node { role: Role::Bridge, period_ns: None, placement: Placement::Rig, reads: vec![], writes });
        }

        let (_, mut writes) = plumbing(Role::Recorder);
        if lockstep {
            writes.push(Edge::of(&topic::STEP_ACK));
        }
        // The recorder reads every recorded topic some node writes.
        let mut reads: Vec<Edge> =
            topic::each_recorded(Recorded).into_iter().filter(|e| nodes.iter().any(|n| n.writes.contains(e))).collect();
        reads.insert(0, Edge::of(&topic::CONTROL));
        nodes.push(Node { role: Role::Recorder, period_ns: None, placement: Placement::Rig, reads, writes });

        let launcher = Node {
            role: Role::Launcher,
            period_ns: None,
            placement: Placement::Rig,
            reads: vec![Edge::of(&topic::READY)],
            writes: vec![Edge::of(&topic::CONTROL), Edge::of(&topic::EVENTS)],
        };
        nodes.push(launcher);
        Self { nodes }
    }

    pub fn node(&self, role: Role) -> Option<&Node> {
        self.nodes.iter().find(|n| n.role == role)
    }

    /// Whether some node other than `not` writes `edge`.
    fn written_by_other(&self, edge: &Edge, not: Role) -> bool {
        self.nodes.iter().any(|n| n.role != not && n.role != Role::Bridge && n.writes.contains(edge))
    }

    /// The loops in the order they start: the plant first (it owns the clock), then each loop
    /// once every loop it reads from has started (the position loop before the attitude loop,
    /// which flies its setpoints). The plant's own inputs are feedback and do not order it.
    pub fn start_order(&self) -> Vec<Role> {
        let loops: Vec<&Node> = self.nodes.iter().filter(|n| n.period_ns.is_some()).collect();
        let mut order: Vec<Role> = vec![];
        while order.len() < loops.len() {
            let next = loops.iter().find(|n| {
                !order.contains(&n.role)
                    && (n.role == Role::Plant
                        || n.reads.iter().all(|e| {
                            loops.iter().all(|w| w.role == n.role || order.contains(&w.role) || !w.writes.contains(e))
                        }))
            });
            match next {
                Some(n) => order.push(n.role),
                // A cycle among the loops (the plant aside): start the rest as declared.
                None => order.extend(loops.iter().map(|n| n.role).filter(|r| !order.contains(r)).collect::<Vec<_>>()),
            }
        }
        order
    }

    /// The order processes stop in: producers first, innermost loop first (the reverse of the
    /// start), then the bridge, and the recorder last, so that it drains what they sent.
    pub fn stop_order(&self) -> Vec<Role> {
        let mut order = self.start_order();
        order.reverse();
        order.extend([Role::Bridge, Role::Recorder].into_iter().filter(|r| self.node(*r).is_some()));
        order
    }

    /// The topics the bridge carries for `role` when it runs on another host: what it reads that
    /// a node here writes goes to it; what it writes, and the remote bridge's clock estimate,
    /// comes back. `None` when the graph has no such loop.
    pub fn bridged(&self, role: Role) -> Option<Vec<(String, Direction)>> {
        let node = self.node(role).filter(|n| n.period_ns.is_some() && n.role != Role::Plant)?;
        let mut out: Vec<(String, Direction)> = node
            .reads
            .iter()
            .filter(|e| self.written_by_other(e, role))
            .map(|e| (e.topic.clone(), Direction::ToRemote))
            .collect();
        out.extend(node.writes.iter().map(|e| (e.topic.clone(), Direction::FromRemote)));
        out.push((topic::CLOCK_OFFSET.name(), Direction::FromRemote));
        Some(out)
    }

    /// Every edge a node writes that the catalogue does not let its role publish: empty for a
    /// graph that agrees with the catalogue (a test holds it so).
    pub fn unlawful_writes(&self) -> Vec<(Role, String)> {
        let mut out = vec![];
        for n in &self.nodes {
            for e in &n.writes {
                let lawful = topic::visit(&e.topic, MayPublish(n.role)).unwrap_or(false);
                if !lawful {
                    out.push((n.role, e.topic.clone()));
                }
            }
        }
        out
    }
}

#[derive(Clone)]
struct Recorded;
impl topic::TopicVisitor for Recorded {
    type Output = Edge;
    fn visit<T: Message>(self, topic: Topic<T>) -> Edge {
        Edge::of(&topic)
    }
}

struct MayPublish(Role);
impl topic::TopicVisitor for MayPublish {
    type Output = bool;
    fn visit<T: Message>(self, topic: Topic<T>) -> bool {
        topic.may_publish(self.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scenario(extra: &str) -> Scenario {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios/default.toml");
        let text = std::fs::read_to_string(path).unwrap() + extra;
        Scenario::from_toml(&text, "default.toml").unwrap_or_else(|e| panic!("{e}"))
    }

    #[test]
    fn start_and_stop_order_follow_the_edges() {
        let g = Graph::of(&scenario(""), None);
        assert_eq!(g.start_order(), [Role::Plant, Role::Position, Role::Attitude]);
        assert_eq!(g.stop_order(), [Role::Attitude, Role::Position, Role::Plant, Role::Recorder]);
        let g = Graph::of(&scenario(""), Some(Role::Attitude));
        assert_eq!(g.stop_order(), [Role::Attitude, Role::Position, Role::Plant, Role::Bridge, Role::Recorder]);
    }

    #[test]
    fn a_remote_attitude_loop_is_bridged_what_it_reads_and_writes() {
        let g = Graph::of(&scenario(""), Some(Role::Attitude));
        let mut got = g.bridged(Role::Attitude).unwrap();
        got.sort();
        use Direction::*;
        // The list this replaced, written by hand.
        let mut want = vec![
            (topic::PLANT_STATE.name(), ToRemote),
            (topic::ATTITUDE_SETPOINT.name(), ToRemote),
            (topic::CONTROL.name(), ToRemote),
            (topic::ROTOR_COMMAND.name(), FromRemote),
            (topic::ATTITUDE_INTERNALS.name(), FromRemote),
            (topic::TIMING.of(Role::Attitude).name(), FromRemote),
            (topic::STATS.of(Role::Attitude).name(), FromRemote),
            (topic::READY.name(), FromRemote),
            (topic::EVENTS.name(), FromRemote),
            (topic::CLOCK_OFFSET.name(), FromRemote),
        ];
        want.sort();
        assert_eq!(got, want);
        assert_eq!(g.node(Role::Attitude).unwrap().placement, Placement::Remote);
        assert!(g.bridged(Role::Plant).is_none() && g.bridged(Role::Recorder).is_none());
    }

    #[test]
    fn without_a_position_loop_the_remote_attitude_loop_sends_its_setpoints_back() {
        let s = scenario("");
        let mut s = s;
        s.position = None;
        let g = Graph::of(&s, Some(Role::Attitude));
        assert!(g.start_order() == [Role::Plant, Role::Attitude]);
        let got = g.bridged(Role::Attitude).unwrap();
        let dir = |name: String| got.iter().find(|(t, _)| *t == name).map(|(_, d)| *d);
        assert_eq!(dir(topic::ATTITUDE_SETPOINT.name()), Some(Direction::FromRemote));
        assert_eq!(dir(topic::REFERENCE.name()), Some(Direction::FromRemote));
    }

    #[test]
    fn every_node_writes_only_what_the_catalogue_lets_its_role_publish() {
        for extra in ["", "[rig]\nmode = \"lockstep\"\n"] {
            let mut s = scenario(extra);
            for remote in [None, Some(Role::Attitude)] {
                let g = Graph::of(&s, remote);
                assert!(g.unlawful_writes().is_empty(), "{:?}", g.unlawful_writes());
                // The recorder reads every recorded topic someone writes, and only those.
                let rec = g.node(Role::Recorder).unwrap();
                assert!(rec.reads.iter().any(|e| e.topic == "plant/state"));
                assert!(!rec.reads.iter().any(|e| e.topic == "estimator/state"), "no sensors");
            }
            s.position = None;
            assert!(Graph::of(&s, None).unlawful_writes().is_empty());
        }
        // And it can tell: the attitude loop may not publish the plant's state.
        let mut g = Graph::of(&scenario(""), None);
        g.nodes.iter_mut().find(|n| n.role == Role::Attitude).unwrap().writes.push(Edge::of(&topic::PLANT_STATE));
        assert_eq!(g.unlawful_writes(), [(Role::Attitude, "plant/state".to_string())]);
    }

    #[test]
    fn a_battery_is_written_by_the_plant_recorded_and_bridged_to_a_remote_attitude_loop() {
        let pack = "[battery]\ncells_in_series = 4\ncapacity_mah = 5000.0\ninternal_resistance_ohm = 0.05\n";
        let g = Graph::of(&scenario(pack), Some(Role::Attitude));
        let battery = Edge::of(&topic::BATTERY);
        assert!(g.node(Role::Plant).unwrap().writes.contains(&battery));
        assert!(g.node(Role::Recorder).unwrap().reads.contains(&battery));
        assert!(g.unlawful_writes().is_empty(), "{:?}", g.unlawful_writes());
        let bridged = g.bridged(Role::Attitude).unwrap();
        assert!(bridged.contains(&(topic::BATTERY.name(), Direction::ToRemote)), "{bridged:?}");
        // Without a pack, no edge anywhere.
        let ideal = Graph::of(&scenario(""), Some(Role::Attitude));
        assert!(ideal.nodes.iter().all(|n| !n.writes.contains(&battery) && !n.reads.contains(&battery)));
    }

    #[test]
    fn lockstep_adds_the_release_and_acknowledgement_edges() {
        let g = Graph::of(&scenario("[rig]\nmode = \"lockstep\"\n"), None);
        let plant = g.node(Role::Plant).unwrap();
        assert!(plant.writes.contains(&Edge::of(&topic::ATTITUDE_RELEASE)));
        assert!(plant.reads.contains(&Edge::of(&topic::STEP_ACK)));
        assert!(g.node(Role::Attitude).unwrap().reads.contains(&Edge::of(&topic::ATTITUDE_RELEASE)));
        let realtime = Graph::of(&scenario(""), None);
        assert!(!realtime.node(Role::Plant).unwrap().writes.contains(&Edge::of(&topic::ATTITUDE_RELEASE)));
    }
}
