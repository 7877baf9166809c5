//! What a ground station asks: setpoints, COMMAND_LONG (answered by
//! COMMAND_ACK) and the parameter protocol.

use super::telemetry::{AUTOPILOT_VERSION, STREAMS};
use super::{Endpoint, Severity, PARAMS};
use hoverguard_schemas::*;
use mavlink::dialects::common::*;
use mavlink::MavHeader;

/// MAV_CMD_INJECT_FAILURE's units and types (PX4's FAILURE_UNIT, FAILURE_TYPE).
const UNIT_GYRO: u32 = 0;
const UNIT_ACCEL: u32 = 1;
const UNIT_BARO: u32 = 3;
const UNIT_VIO: u32 = 6;
const UNIT_DISTANCE: u32 = 7;
const TYPE_OK: u32 = 0;
const TYPE_SLOW: u32 = 5;
const TYPE_DELAYED: u32 = 6;

impl Endpoint {
    pub(super) fn setpoint(
        &mut self,
        m: &SET_POSITION_TARGET_LOCAL_NED_DATA,
    ) -> Result<(), String> {
        if !self.for_us(m.target_system, m.target_component)
            || m.coordinate_frame != MavFrame::MAV_FRAME_LOCAL_NED
            || m.type_mask
                .contains(PositionTargetTypemask::POSITION_TARGET_TYPEMASK_Z_IGNORE)
        {
            return Ok(());
        }
        let z_ref = -(m.z as f64);
        let (lo, hi) = (self.cfg.z_ref_min, self.cfg.z_ref_max);
        if !(z_ref.is_finite() && (lo..=hi).contains(&z_ref)) {
            self.refused.values += 1;
            let why = format!("setpoint z_ref {z_ref} outside [{lo}, {hi}]");
            self.text(Severity::MAV_SEVERITY_WARNING, &why);
            return Err(why);
        }
        self.publish(command(COMMAND_SET_Z_REF, 0, 0, z_ref, 0.0));
        Ok(())
    }

    pub(super) fn command(
        &mut self,
        from: &MavHeader,
        m: &COMMAND_LONG_DATA,
    ) -> Result<(), String> {
        if !self.for_us(m.target_system, m.target_component) {
            return Ok(());
        }
        let result = match m.command {
            MavCmd::MAV_CMD_INJECT_FAILURE => self.inject(m),
            MavCmd::MAV_CMD_DO_SET_MODE => self.set_mode(m),
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL => self.set_interval(m),
            MavCmd::MAV_CMD_REQUEST_MESSAGE => self.request(m),
            _ => MavResult::MAV_RESULT_UNSUPPORTED,
        };
        self.send(&MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
            command: m.command,
            result,
            progress: 0,
            result_param2: 0,
            target_system: from.system_id as u8,
            target_component: from.component_id,
        }));
        match result {
            MavResult::MAV_RESULT_ACCEPTED => Ok(()),
            r => Err(format!("command {:?}: {r:?}", m.command)),
        }
    }

    /// 420 onto the harness's faults; denied while SYS_FAILURE_EN is 0.
    fn inject(&mut self, m: &COMMAND_LONG_DATA) -> MavResult {
        let (unit, kind, instance) = (m.param1 as u32, m.param2 as u32, m.param3 as u32);
        let target = match unit {
            UNIT_BARO | UNIT_DISTANCE => COMMAND_TARGET_ALTIMETER,
            UNIT_ACCEL => COMMAND_TARGET_IMU,
            // an emulated SLAM loses tracking; no other source takes faults here
            UNIT_VIO if self.vision_faults => COMMAND_TARGET_VISION,
            UNIT_GYRO => return MavResult::MAV_RESULT_UNSUPPORTED,
            _ => return MavResult::MAV_RESULT_UNSUPPORTED,
        };
        // one sensor of each: instance 0 (all) or 1
        if instance > 1 {
            return MavResult::MAV_RESULT_DENIED;
        }
        if !self.params.sys_failure_en {
            self.text(
                Severity::MAV_SEVERITY_WARNING,
                "failure injection denied: SYS_FAILURE_EN 0",
            );
            return MavResult::MAV_RESULT_DENIED;
        }
        // a vision fault acts as a loss of tracking only
        let lost = [TYPE_OK, FAULT_OFF, FAULT_INTERMITTENT];
        if target == COMMAND_TARGET_VISION && !lost.contains(&kind) {
            return MavResult::MAV_RESULT_UNSUPPORTED;
        }
        let (c, what) = match kind {
            TYPE_OK => (command(COMMAND_CLEAR_FAULT, target, 0, 0.0, 0.0), "cleared"),
            FAULT_OFF => (command(COMMAND_FAULT, target, kind, 0.0, 0.0), "OFF"),
            FAULT_STUCK => (command(COMMAND_FAULT, target, kind, 0.0, 0.0), "STUCK"),
            FAULT_GARBAGE => (command(COMMAND_FAULT, target, kind, 0.0, 0.0), "GARBAGE"),
            FAULT_WRONG => {
                let off = self.cfg.wrong_offset_m;
                (command(COMMAND_FAULT, target, kind, off, 0.0), "WRONG")
            }
            FAULT_INTERMITTENT => {
                let (on, off) = (self.cfg.intermittent_on_s, self.cfg.intermittent_off_s);
                (
                    command(COMMAND_FAULT, target, kind, on, off),
                    "INTERMITTENT",
                )
            }
            TYPE_SLOW | TYPE_DELAYED => return MavResult::MAV_RESULT_UNSUPPORTED,
            _ => return MavResult::MAV_RESULT_UNSUPPORTED,
        };
        self.publish(c);
        let m = format!("injected fault: {} {what}", sensor_name(target));
        self.text(Severity::MAV_SEVERITY_WARNING, &m);
        MavResult::MAV_RESULT_ACCEPTED
    }

    /// 176: custom mode's low byte is the law (base mode must enable it).
    fn set_mode(&mut self, m: &COMMAND_LONG_DATA) -> MavResult {
        let base = m.param1 as u32;
        let law = m.param2 as u32 & 0xff;
        if base & 1 == 0 || law > 2 {
            self.refused.values += 1;
            return MavResult::MAV_RESULT_DENIED;
        }
        self.set_law(law as u8);
        MavResult::MAV_RESULT_ACCEPTED
    }

    fn set_law(&mut self, law: u8) {
        if law != self.params.law {
            self.params.law = law;
            let m = format!("law {}", ["PD", "FTC1", "FTC2"][law as usize]);
            self.text(Severity::MAV_SEVERITY_INFO, &m);
        }
        self.publish(command(COMMAND_SET_LAW, law as u32, 0, 0.0, 0.0));
    }

    /// 511: param1 the message, param2 the interval [µs] (0 default, −1 off).
    fn set_interval(&mut self, m: &COMMAND_LONG_DATA) -> MavResult {
        let Some(i) = STREAMS.iter().position(|(id, _)| *id == m.param1 as u32) else {
            return MavResult::MAV_RESULT_UNSUPPORTED;
        };
        let us = m.param2;
        self.intervals_us[i] = if us == 0.0 {
            STREAMS[i].1 * 1000
        } else if us < 0.0 {
            0
        } else if us.is_finite() && us >= 1.0 {
            us.min(1e9) as u32
        } else {
            self.refused.values += 1;
            return MavResult::MAV_RESULT_DENIED;
        };
        self.next_due[i] = 0.0;
        MavResult::MAV_RESULT_ACCEPTED
    }

    /// 512: one message of a stream or AUTOPILOT_VERSION at the next step.
    fn request(&mut self, m: &COMMAND_LONG_DATA) -> MavResult {
        let id = m.param1 as u32;
        if id == AUTOPILOT_VERSION || STREAMS.iter().any(|(s, _)| *s == id) {
            self.once.push(id);
            MavResult::MAV_RESULT_ACCEPTED
        } else {
            MavResult::MAV_RESULT_UNSUPPORTED
        }
    }

    pub(super) fn param_value(&mut self, i: usize) {
        let p = &self.params;
        let v = match i {
            0 => p.sys_failure_en as u8 as f32,
            1 => p.j_th as f32,
            _ => p.law as f32,
        };
        self.send(&MavMessage::PARAM_VALUE(PARAM_VALUE_DATA {
            param_value: v,
            param_count: PARAMS.len() as u16,
            param_index: i as u16,
            param_id: PARAMS[i].into(),
            param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
        }));
    }

    pub(super) fn param_read(&mut self, m: &PARAM_REQUEST_READ_DATA) -> Result<(), String> {
        let i = if m.param_index >= 0 {
            Some(m.param_index as usize).filter(|i| *i < PARAMS.len())
        } else {
            param_index(m.param_id.to_str().unwrap_or(""))
        };
        match i {
            Some(i) => {
                self.param_value(i);
                Ok(())
            }
            None => Err(format!("no parameter {:?}", m.param_id.to_str())),
        }
    }

    /// A refused value is answered by the current one.
    pub(super) fn param_set(&mut self, m: &PARAM_SET_DATA) -> Result<(), String> {
        let name = m.param_id.to_str().unwrap_or("").to_string();
        let Some(i) = param_index(&name) else {
            return Err(format!("no parameter {name:?}"));
        };
        let v = m.param_value as f64;
        let ok = match i {
            0 if v == 0.0 || v == 1.0 => {
                self.params.sys_failure_en = v == 1.0;
                true
            }
            1 if v.is_finite() && v >= 0.0 => {
                self.params.j_th = v;
                self.publish(command(COMMAND_SET_J_TH, 0, 0, v, 0.0));
                true
            }
            2 if [0.0, 1.0, 2.0].contains(&v) => {
                self.set_law(v as u8);
                true
            }
            _ => false,
        };
        self.param_value(i);
        if ok {
            Ok(())
        } else {
            self.refused.values += 1;
            let why = format!("{name} = {v} refused");
            self.text(Severity::MAV_SEVERITY_NOTICE, &why);
            Err(why)
        }
    }
}

fn param_index(name: &str) -> Option<usize> {
    PARAMS
        .iter()
        .position(|p| *p == name.trim_end_matches('\0'))
}

fn command(kind: u32, target: u32, fault: u32, value: f64, value2: f64) -> CommandSample {
    CommandSample {
        kind,
        target,
        fault,
        value,
        value2,
        ..Default::default()
    }
}

pub fn sensor_name(target: u32) -> &'static str {
    match target {
        COMMAND_TARGET_ALTIMETER => "altimeter",
        COMMAND_TARGET_IMU => "IMU",
        _ => "vision",
    }
}
