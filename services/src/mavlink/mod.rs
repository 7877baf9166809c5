//! The ground station's endpoint as a pure state machine: datagrams in,
//! datagrams and flight commands out, the flight's samples read at each
//! step. The `mavlink` node (`crate::nodes::MavlinkNode`) hosts it; its
//! executor owns the socket.
//!
//! `custom_mode` of HEARTBEAT is `law | mode << 8`: law 0 PD, 1 FTC1,
//! 2 FTC2; mode as `v_ref`'s (0 nominal, 1 FTC1, 2 FTC2, 3 stopped,
//! 4 altimeter hold).

pub mod commands;
pub mod telemetry;
pub mod wire;

#[cfg(test)]
mod tests;

use crate::scenario::mavlink::MavlinkConfig;
use hoverguard_schemas::CommandSample;
use mavlink::dialects::common::*;
use telemetry::{Telemetry, STREAMS};
use wire::{Frame, Key, Wire};

/// STATUSTEXT severities used.
pub use mavlink::dialects::common::MavSeverity as Severity;

/// The parameters, in their index order (values as C casts to float).
pub const PARAMS: [&str; 3] = ["SYS_FAILURE_EN", "FD_J_TH", "FTC_LAW"];

/// The parameters a ground station reads and sets.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Params {
    pub sys_failure_en: bool,
    pub j_th: f64,
    pub law: u8,
}

/// Counts of what was refused, by reason.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Refused {
    /// Datagrams, or parts of them, that were no valid frame.
    pub garbage: u64,
    /// Commanding messages unsigned or wrongly signed while a key is set.
    pub unsigned: u64,
    /// Setpoints and commands whose values were refused.
    pub values: u64,
}

pub struct Endpoint {
    wire: Wire,
    system_id: u8,
    component_id: u8,
    pub params: Params,
    /// Interval of each of [`STREAMS`] [µs]; 0 off.
    pub intervals_us: [u32; STREAMS.len()],
    /// When each is next due [s].
    next_due: [f64; STREAMS.len()],
    /// Messages asked for once (MAV_CMD_REQUEST_MESSAGE).
    once: Vec<u32>,
    cfg: MavlinkConfig,
    max_range_m: f64,
    /// The vision source takes injected faults (the emulated SLAM).
    pub vision_faults: bool,
    pub refused: Refused,
    /// The last telemetry read, for changes worth a STATUSTEXT.
    last: Option<Telemetry>,
    out: Vec<Vec<u8>>,
    commands: Vec<CommandSample>,
}

impl Endpoint {
    pub fn new(cfg: &MavlinkConfig, key: Option<&Key>, params: Params, max_range_m: f64) -> Self {
        Self {
            wire: Wire::new(key, cfg.system_id, cfg.component_id),
            system_id: cfg.system_id,
            component_id: cfg.component_id,
            params,
            intervals_us: STREAMS.map(|(_, ms)| ms * 1000),
            next_due: [0.0; STREAMS.len()],
            once: Vec::new(),
            cfg: cfg.clone(),
            max_range_m,
            vision_faults: false,
            refused: Refused::default(),
            last: None,
            out: Vec::new(),
            commands: Vec::new(),
        }
    }

    pub fn signing(&self) -> bool {
        self.wire.signing()
    }

    /// One datagram from the socket: its frames handled in order. Returns
    /// the frames taken and the first refusal.
    pub fn offer(&mut self, datagram: &[u8]) -> (usize, Option<String>) {
        let d = self.wire.decode(datagram);
        self.refused.garbage += d.refused as u64;
        let mut why = d.why;
        let n = d.frames.len();
        for f in d.frames {
            if let Err(e) = self.handle(f) {
                why.get_or_insert(e);
            }
        }
        (n, why)
    }

    fn handle(&mut self, f: Frame) -> Result<(), String> {
        let id = mavlink::Message::message_id(&f.msg);
        if self.wire.signing() && !f.signed && wire::COMMANDING.contains(&id) {
            self.refused.unsigned += 1;
            return Err(format!(
                "message {id} refused: not signed with the vehicle's key"
            ));
        }
        match f.msg {
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(m) => self.setpoint(&m),
            MavMessage::COMMAND_LONG(m) => self.command(&f.header, &m),
            MavMessage::PARAM_REQUEST_LIST(m)
                if self.for_us(m.target_system, m.target_component) =>
            {
                for i in 0..PARAMS.len() {
                    self.param_value(i);
                }
                Ok(())
            }
            MavMessage::PARAM_REQUEST_READ(m)
                if self.for_us(m.target_system, m.target_component) =>
            {
                self.param_read(&m)
            }
            MavMessage::PARAM_SET(m) if self.for_us(m.target_system, m.target_component) => {
                self.param_set(&m)
            }
            MavMessage::MISSION_REQUEST_LIST(m)
                if self.for_us(m.target_system, m.target_component) =>
            {
                self.send(&MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
                    count: 0,
                    target_system: f.header.system_id as u8,
                    target_component: f.header.component_id,
                    mission_type: m.mission_type,
                    opaque_id: 0,
                }));
                Ok(())
            }
            _ => Ok(()),
        }
    }

    /// Addressed to this vehicle (0: every system, every component).
    fn for_us(&self, system: u8, component: u8) -> bool {
        (system == 0 || system == self.system_id)
            && (component == 0 || component == self.component_id)
    }

    /// The step at one tick: STATUSTEXT for what changed, then every stream due.
    pub fn step(&mut self, t: &Telemetry) {
        self.changes(t);
        let custom_mode = self.params.law as u32 | (t.mode as u32) << 8;
        for (i, (id, _)) in STREAMS.iter().enumerate() {
            let iv = self.intervals_us[i] as f64 / 1e6;
            if iv <= 0.0 || t.t_s + 1e-9 < self.next_due[i] {
                continue;
            }
            // on the interval's grid; a late step does not bunch them up
            self.next_due[i] = if t.t_s - self.next_due[i] > iv {
                t.t_s + iv
            } else {
                self.next_due[i] + iv
            };
            for m in telemetry::message(*id, t, custom_mode, self.max_range_m) {
                self.send(&m);
            }
        }
        for id in std::mem::take(&mut self.once) {
            for m in telemetry::message(id, t, custom_mode, self.max_range_m) {
                self.send(&m);
            }
        }
    }

    /// What changed since the last step, told as STATUSTEXT.
    fn changes(&mut self, t: &Telemetry) {
        let Some(was) = self.last.replace(*t) else {
            return;
        };
        if t.alarm != was.alarm {
            let m = if t.alarm {
                format!(
                    "alarm: J_eval {:.3} > J_th {:.3}",
                    t.j_eval, self.params.j_th
                )
            } else {
                "alarm cleared".to_string()
            };
            self.text(Severity::MAV_SEVERITY_WARNING, &m);
        }
        if t.mode != was.mode {
            let m = format!("mode {}", mode_name(t.mode));
            self.text(Severity::MAV_SEVERITY_INFO, &m);
        }
        for (bit, what) in DEGRADED {
            if t.degraded & bit != was.degraded & bit {
                let on = t.degraded & bit != 0;
                let m = format!("{} {what}", if on { "degraded:" } else { "recovered:" });
                self.text(Severity::MAV_SEVERITY_WARNING, &m);
            }
        }
        for (i, s) in INPUTS.iter().enumerate() {
            if t.incarnations[i] > was.incarnations[i] {
                let m = format!(
                    "restart: {s}'s publisher, incarnation {}",
                    t.incarnations[i]
                );
                self.text(Severity::MAV_SEVERITY_NOTICE, &m);
            }
        }
    }

    /// A STATUSTEXT of at most 50 characters (longer ones cut).
    pub fn text(&mut self, severity: Severity, text: &str) {
        let cut: String = text.chars().take(50).collect();
        self.send(&MavMessage::STATUSTEXT(STATUSTEXT_DATA {
            severity,
            text: cut.as_str().into(),
            id: 0,
            chunk_seq: 0,
        }));
    }

    fn send(&mut self, m: &MavMessage) {
        let d = self.wire.encode(m);
        self.out.push(d);
    }

    fn publish(&mut self, c: CommandSample) {
        self.commands.push(c);
    }

    /// Takes what the last offers and step made.
    pub fn take(&mut self) -> (Vec<Vec<u8>>, Vec<CommandSample>) {
        (
            std::mem::take(&mut self.out),
            std::mem::take(&mut self.commands),
        )
    }

    pub fn cfg(&self) -> &MavlinkConfig {
        &self.cfg
    }
}

/// v_ref's degraded bits, as STATUSTEXT names them.
const DEGRADED: [(u8, &str); 4] = [
    (1, "detector down, PD"),
    (2, "vision down, command held"),
    (4, "altitude on the altimeter"),
    (8, "setpoints stopped, z_ref held"),
];

/// The endpoint's inputs, in [`Telemetry::incarnations`]' order.
pub const INPUTS: [&str; 5] = ["altimeter", "imu", "pose", "fault_status", "v_ref"];

fn mode_name(m: u8) -> &'static str {
    match m {
        0 => "nominal",
        1 => "FTC1",
        2 => "FTC2",
        3 => "stopped",
        4 => "altimeter hold",
        _ => "unknown",
    }
}
