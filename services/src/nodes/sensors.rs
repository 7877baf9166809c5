//! The sensors node: the range, the IMU and the shared 0.2 s sample (eq. 13), with their fault models.

#[allow(unused_imports)]
use super::shared::*;
use crate::faults::DrawState;
use crate::faults::FaultModel;
use crate::faults::Target;
use crate::faults::MAX_FAULTS;
use crate::faults::MAX_INJECTED;
use crate::node::Node;
use crate::node::NodeError;
use crate::node::NodeState;
use crate::node::RunArgs;
use crate::rng::Pcg64;
use crate::scenario::Scenario;
use crate::sensors::SensorInput;
use crate::sensors::SensorState;
use crate::sensors::Sensors;
use crate::sensors::SharedAltimeter;
use bytemuck::Pod;
use bytemuck::Zeroable;
use hoverguard_runtime::LoopId;
use hoverguard_runtime::TickCtx;
use hoverguard_schemas::AltimeterSample;
use hoverguard_schemas::ImuSample;
use hoverguard_schemas::PlantTruth;
use hoverguard_schemas::SENSOR_RANGE_NONFINITE;
use hoverguard_schemas::SENSOR_RANGE_NO_ECHO;
use hoverguard_schemas::SENSOR_SHARED_NONFINITE;
use hoverguard_schemas::SENSOR_SHARED_NO_ECHO;
use hoverguard_schemas::{COMMAND_TARGET_ALTIMETER, COMMAND_TARGET_IMU};
/// The sub-rate of the sensors node: the shared altimeter sample (0.2 s).
pub const LOOP_ALTIMETER: &str = "altimeter";

/// 100 Hz acquisition of range and IMU, with the 0.2 s shared sample.
pub struct SensorsNode {
    sensors: Sensors,
    /// The shared sample in force, held between shares.
    shared: SharedAltimeter,
    altimeter: LoopId,
    /// A ground station injects its faults (`mavlink.enabled`).
    commands: Commands,
    /// The tick of the next step, at which an injected fault begins.
    next_tick: u64,
}

impl Node for SensorsNode {
    type In = (PlantTruth,);
    type Out = (AltimeterSample, ImuSample);
    type State = SensorsState;

    fn new(s: &Scenario, a: &RunArgs) -> Result<Self, NodeError> {
        let faults = FaultModel::new(
            &s.faults,
            &[Target::Altimeter, Target::Imu],
            a.rng,
            a.seed,
            s.tick_s(),
        );
        Ok(Self {
            sensors: Sensors::new(
                s.sensors.clone(),
                faults,
                s.shared_period_ns as f64 / 1e9,
                a.seed,
                s.plant.z0,
            ),
            shared: SharedAltimeter::default(),
            altimeter: a
                .schedule
                .id(LOOP_ALTIMETER)
                .map_err(|source| NodeError::Schedule {
                    node: "sensors",
                    source,
                })?,
            commands: Commands::of(s),
            next_tick: 0,
        })
    }

    fn ingress(&self) -> Option<crate::node::Ingress> {
        self.commands.ingress()
    }

    /// A ground station's fault on the altimeter or the IMU
    /// (MAV_CMD_INJECT_FAILURE), from the next step until cleared.
    fn offer(&mut self, bytes: &[u8]) -> (usize, Option<String>) {
        let c = match self.commands.take(bytes) {
            Ok(c) => c,
            Err(none) => return none,
        };
        let st = self.sensors.state();
        let current = if c.target == COMMAND_TARGET_IMU {
            st.last_y_i
        } else {
            st.last_range
        };
        let targets = [COMMAND_TARGET_ALTIMETER, COMMAND_TARGET_IMU];
        fault_command(
            &mut self.sensors.faults,
            &c,
            &targets,
            self.next_tick,
            current,
        )
    }

    /// Tick 0's readings under LET, before any step: the start's height
    /// as the range and the shared sample, at rest.
    fn initial(&self, (alt, imu): (&mut AltimeterSample, &mut ImuSample)) {
        let st = self.sensors.state();
        let y = st.last_range;
        alt.y_range = y;
        alt.shared = [y, 0.0, st.last_y_i];
        alt.shared_tick = 0;
        alt.delta = 0.0;
        alt.range_valid = 1;
        alt.fault_active = 0;
        alt.flags = if y.is_finite() {
            0
        } else {
            SENSOR_RANGE_NONFINITE | SENSOR_SHARED_NONFINITE
        };
        imu.y_i = st.last_y_i;
        imu.flags = 0;
    }

    fn step(
        &mut self,
        ctx: &TickCtx<'_>,
        (x,): (&PlantTruth,),
        (alt, imu): (&mut AltimeterSample, &mut ImuSample),
    ) {
        self.next_tick = ctx.tick + 1;
        let o = self.sensors.step(SensorInput {
            tick: ctx.tick,
            z: x.z,
            v: x.v,
            shared_due: ctx.due(self.altimeter),
        });
        if let Some(sh) = o.shared {
            self.shared = sh;
        }
        alt.y_range = o.y_range;
        alt.shared = [self.shared.y_r, self.shared.dy_r, self.shared.y_i];
        alt.shared_tick = self.shared.tick;
        alt.delta = o.fault.delta;
        alt.range_valid = o.range_valid as u8;
        alt.fault_active = (o.fault.active() || o.imu_fault.active()) as u8;
        // a non-finite reading is data: flagged for the consumers to reject
        alt.flags = if o.y_range.is_finite() {
            0
        } else {
            SENSOR_RANGE_NONFINITE
        } | if alt.shared.iter().all(|x| x.is_finite()) {
            0
        } else {
            SENSOR_SHARED_NONFINITE
        };
        if let Some(m) = self.sensors.config().max_range {
            // no echo: at the sensor's maximum range
            if o.y_range >= m {
                alt.flags |= SENSOR_RANGE_NO_ECHO;
            }
            if alt.shared[0] >= m {
                alt.flags |= SENSOR_SHARED_NO_ECHO;
            }
        }
        imu.y_i = o.y_i;
        imu.flags = if o.y_i.is_finite() {
            0
        } else {
            SENSOR_RANGE_NONFINITE
        };
    }
}

impl NodeState<SensorsNode> for SensorsState {
    fn of(n: &SensorsNode) -> Self {
        let mut s = Self::of_parts(&n.sensors, &n.shared);
        s.next_tick = n.next_tick;
        s.injected = injected_of(&n.sensors.faults);
        s.cursor = n.commands.cursor;
        s
    }
    fn restore_into(&self, n: &mut SensorsNode) {
        n.shared = self.restore_parts(&mut n.sensors);
        n.next_tick = self.next_tick;
        n.commands.cursor = self.cursor;
        let targets = [COMMAND_TARGET_ALTIMETER, COMMAND_TARGET_IMU];
        restore_injected(&mut n.sensors.faults, &self.injected, &targets);
    }
}

/// A shared altimeter sample, with a presence flag where it is optional.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
pub struct SharedState {
    pub present: u64,
    pub tick: u64,
    pub y_r: f64,
    pub dy_r: f64,
    pub y_i: f64,
}

impl SharedState {
    fn of(s: Option<&SharedAltimeter>) -> Self {
        s.map_or(Self::default(), |s| Self {
            present: 1,
            tick: s.tick,
            y_r: s.y_r,
            dy_r: s.dy_r,
            y_i: s.y_i,
        })
    }

    fn get(&self) -> Option<SharedAltimeter> {
        (self.present != 0).then_some(SharedAltimeter {
            y_r: self.y_r,
            dy_r: self.dy_r,
            y_i: self.y_i,
            tick: self.tick,
        })
    }
}

#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
pub struct SensorsState {
    /// Noise generator of range and IMU.
    pub rng: [u64; 4],
    pub last_range: f64,
    pub last_y_i: f64,
    pub y_r_prev: f64,
    /// The sensor's last shared sample (eq. 13's derivative memory).
    pub last_shared: SharedState,
    /// The shared sample the node publishes until the next share.
    pub held: SharedState,
    /// Each fault's random draw, by fault index (MAX_FAULTS).
    pub draws: [DrawState; MAX_FAULTS],
    /// The faults a ground station injected, and the next step's tick.
    pub injected: [InjectedState; MAX_INJECTED],
    pub next_tick: u64,
    pub cursor: CommandCursor,
}

impl SensorsState {
    pub fn of_parts(s: &Sensors, held: &SharedAltimeter) -> Self {
        let st: SensorState = s.state();
        Self {
            rng: st.rng.words(),
            last_range: st.last_range,
            last_y_i: st.last_y_i,
            y_r_prev: st.y_r_prev,
            last_shared: SharedState::of(st.last_shared.as_ref()),
            held: SharedState::of(Some(held)),
            draws: s.faults.draws(),
            injected: [InjectedState::default(); MAX_INJECTED],
            next_tick: 0,
            cursor: CommandCursor::default(),
        }
    }

    /// Restores the sensors and returns the held shared sample.
    pub fn restore_parts(&self, s: &mut Sensors) -> SharedAltimeter {
        s.set_state(SensorState {
            rng: Pcg64::from_words(self.rng),
            last_range: self.last_range,
            last_y_i: self.last_y_i,
            y_r_prev: self.y_r_prev,
            last_shared: self.last_shared.get(),
        });
        s.faults.set_draws(&self.draws);
        self.held.get().unwrap_or_default()
    }
}
