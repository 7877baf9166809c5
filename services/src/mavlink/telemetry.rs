//! What the endpoint sends on its own: its streams, their intervals, and
//! the messages built from the flight's samples.

use mavlink::dialects::common::*;

/// The periodic streams, by MAVLink message id, with their first intervals [ms].
pub const STREAMS: [(u32, u32); 6] = [
    (0, 1000),  // HEARTBEAT
    (1, 1000),  // SYS_STATUS
    (141, 200), // ALTITUDE
    (132, 200), // DISTANCE_SENSOR
    (32, 200),  // LOCAL_POSITION_NED
    (251, 500), // NAMED_VALUE_FLOAT (r1, r2, J_eval)
];

/// AUTOPILOT_VERSION: only asked for (MAV_CMD_REQUEST_MESSAGE).
pub const AUTOPILOT_VERSION: u32 = 148;

/// Sensors of SYS_STATUS: the altimeter, vision and the accelerometer.
pub const SENSORS: MavSysStatusSensor = MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    .union(MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_VISION_POSITION)
    .union(MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_3D_ACCEL);

/// What the flight's samples say at one tick, as the endpoint reads them.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Telemetry {
    pub tick: u64,
    pub t_s: f64,
    /// The range reading y_r [m] and whether it is finite.
    pub y_range: f64,
    /// The altitude the law uses (z_ref − e) [m], and the IMU's velocity.
    pub height: f64,
    pub vz: f64,
    pub z_ref: f64,
    pub r1: f64,
    pub r2: f64,
    pub j_eval: f64,
    /// The detector flags a sensor (eq. 16).
    pub alarm: bool,
    pub vision_ok: bool,
    pub imu_ok: bool,
    /// v_ref's mode and degraded bits.
    pub mode: u8,
    pub degraded: u8,
    /// Each input's publisher incarnation, for restarts.
    pub incarnations: [u32; 5],
}

/// The stream's message at `t`.
pub fn message(id: u32, t: &Telemetry, custom_mode: u32, max_range_m: f64) -> Vec<MavMessage> {
    let ms = (t.t_s * 1e3) as u32;
    match id {
        0 => vec![MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode,
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: MavAutopilot::MAV_AUTOPILOT_GENERIC,
            base_mode: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
                | MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED
                | MavModeFlag::MAV_MODE_FLAG_GUIDED_ENABLED,
            system_status: MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        })],
        1 => {
            let mut health = SENSORS;
            if t.alarm {
                health.remove(MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE);
            }
            if !t.vision_ok {
                health.remove(MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_VISION_POSITION);
            }
            if !t.imu_ok {
                health.remove(MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_3D_ACCEL);
            }
            vec![MavMessage::SYS_STATUS(SYS_STATUS_DATA {
                onboard_control_sensors_present: SENSORS,
                onboard_control_sensors_enabled: SENSORS,
                onboard_control_sensors_health: health,
                voltage_battery: u16::MAX,
                current_battery: -1,
                battery_remaining: -1,
                ..Default::default()
            })]
        }
        141 => vec![MavMessage::ALTITUDE(ALTITUDE_DATA {
            time_usec: (t.t_s * 1e6) as u64,
            altitude_monotonic: t.height as f32,
            altitude_local: t.height as f32,
            altitude_relative: t.height as f32,
            altitude_amsl: f32::NAN,
            altitude_terrain: f32::NAN,
            bottom_clearance: t.y_range as f32,
        })],
        132 => vec![MavMessage::DISTANCE_SENSOR(distance(t, ms, max_range_m))],
        32 => vec![MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
            time_boot_ms: ms,
            z: -t.height as f32,
            vz: -t.vz as f32,
            ..Default::default()
        })],
        251 => [("r1", t.r1), ("r2", t.r2), ("J_eval", t.j_eval)]
            .into_iter()
            .map(|(n, v)| {
                MavMessage::NAMED_VALUE_FLOAT(NAMED_VALUE_FLOAT_DATA {
                    time_boot_ms: ms,
                    value: v as f32,
                    name: n.into(),
                })
            })
            .collect(),
        AUTOPILOT_VERSION => vec![MavMessage::AUTOPILOT_VERSION(AUTOPILOT_VERSION_DATA {
            capabilities: MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_MAVLINK2
                | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST,
            flight_sw_version: version_word(),
            ..Default::default()
        })],
        _ => Vec::new(),
    }
}

/// DISTANCE_SENSOR in cm; a non-finite reading is sent with quality 1.
fn distance(t: &Telemetry, ms: u32, max_range_m: f64) -> DISTANCE_SENSOR_DATA {
    let finite = t.y_range.is_finite();
    DISTANCE_SENSOR_DATA {
        time_boot_ms: ms,
        min_distance: 0,
        max_distance: (max_range_m * 100.0).clamp(0.0, u16::MAX as f64) as u16,
        current_distance: if finite {
            (t.y_range * 100.0).clamp(0.0, u16::MAX as f64) as u16
        } else {
            u16::MAX
        },
        mavtype: MavDistanceSensor::MAV_DISTANCE_SENSOR_LASER,
        orientation: MavSensorOrientation::MAV_SENSOR_ROTATION_PITCH_270,
        signal_quality: if finite { 0 } else { 1 },
        ..Default::default()
    }
}

/// The crate's version as MAVLink packs it: major, minor, patch, type.
fn version_word() -> u32 {
    let v: Vec<u32> = env!("CARGO_PKG_VERSION")
        .split('.')
        .map(|p| p.parse().unwrap_or(0))
        .collect();
    (v[0] << 24) | (v.get(1).copied().unwrap_or(0) << 16) | (v.get(2).copied().unwrap_or(0) << 8)
}
