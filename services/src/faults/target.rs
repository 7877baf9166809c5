//! What a fault acts on: a sensor, a stream, a service's process or a CPU.

use serde::{Deserialize, Serialize};

/// What a fault acts on: a sensor, a service's process, or a CPU.
#[derive(Clone, Debug, PartialEq, Eq, Default)]
pub enum Target {
    /// The range/baro altimeter, y = z + δ (eq. 13). PX4: `distance_sensor`, `baro`.
    #[default]
    Altimeter,
    /// The IMU's vertical velocity y_i. PX4: `accel`.
    Imu,
    /// The SLAM pose y_v. PX4: `vio`.
    Vision,
    /// A service's process, by its name in the flight graph (`runtime launch` only).
    Service(String),
    /// A stream, by its name (`runtime launch` only): its publisher's runner
    /// injects the fault, so no node knows of it.
    Stream(String),
    /// A CPU of the machine (`cpu_hog`; `runtime launch` only).
    Cpu,
}

impl Target {
    pub fn name(&self) -> &str {
        match self {
            Target::Altimeter => "altimeter",
            Target::Imu => "imu",
            Target::Vision => "vision",
            Target::Service(s) | Target::Stream(s) => s,
            Target::Cpu => "cpu",
        }
    }

    pub fn parse(s: &str) -> Self {
        match s {
            "altimeter" | "distance_sensor" | "baro" => Target::Altimeter,
            "imu" | "accel" => Target::Imu,
            "vision" | "vio" => Target::Vision,
            "cpu" => Target::Cpu,
            other
                if hoverguard_schemas::Stream::ALL
                    .iter()
                    .any(|x| x.name() == other) =>
            {
                Target::Stream(other.to_string())
            }
            other => Target::Service(other.to_string()),
        }
    }

    /// A sensor, whose faults fly in both executors.
    pub fn is_sensor(&self) -> bool {
        matches!(self, Target::Altimeter | Target::Imu | Target::Vision)
    }
}

impl Serialize for Target {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(self.name())
    }
}

impl<'de> Deserialize<'de> for Target {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        Ok(Target::parse(&String::deserialize(d)?))
    }
}
