//! `[mavlink]`: the ground station's endpoint (the `mavlink` service):
//! its socket, its identity, its parameters' first values, its signing key
//! and the bounds of what a ground station may command.

use crate::check::{Check, ScenarioError};
use serde::{Deserialize, Serialize};
use std::net::SocketAddr;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MavlinkConfig {
    /// Adds the `mavlink` service to the flight graph.
    pub enabled: bool,
    /// The endpoint's own UDP socket.
    pub bind: String,
    /// Where telemetry goes: the ground station's `udpin` address.
    pub gcs: String,
    /// Binding beyond loopback must be asked for (`runtime doctor` warns).
    pub allow_remote: bool,
    pub system_id: u8,
    pub component_id: u8,
    /// A 0600 file holding the MAVLink 2 signing key, 64 hex digits;
    /// empty: no signing, and a warning that anyone on `bind` commands.
    pub key_file: String,
    /// `SYS_FAILURE_EN`'s first value: 0 refuses every injection.
    pub sys_failure_en: bool,
    /// A setpoint's z_ref must lie in [z_ref_min, z_ref_max] [m].
    pub z_ref_min: f64,
    pub z_ref_max: f64,
    /// FAILURE_TYPE_WRONG: the offset it adds to the reading [m].
    pub wrong_offset_m: f64,
    /// FAILURE_TYPE_INTERMITTENT: mean on and off times [s].
    pub intermittent_on_s: f64,
    pub intermittent_off_s: f64,
}

impl Default for MavlinkConfig {
    fn default() -> Self {
        Self {
            enabled: false,
            bind: "127.0.0.1:14580".into(),
            gcs: "127.0.0.1:14550".into(),
            allow_remote: false,
            system_id: 1,
            component_id: 1,
            key_file: String::new(),
            sys_failure_en: false,
            z_ref_min: 0.1,
            z_ref_max: 3.0,
            wrong_offset_m: 0.3,
            intermittent_on_s: 0.5,
            intermittent_off_s: 0.5,
        }
    }
}

impl MavlinkConfig {
    /// Left out of a scenario's copy when it is the default.
    pub fn is_default(&self) -> bool {
        *self == Self::default()
    }

    pub fn bind_addr(&self, c: &Check) -> Result<SocketAddr, ScenarioError> {
        let a = addr(c, "bind", &self.bind)?;
        if !a.ip().is_loopback() && !self.allow_remote {
            return Err(c.bad(
                "bind",
                format!("{a} is beyond loopback: set mavlink.allow_remote = true to let other machines command the vehicle"),
            ));
        }
        if a.port() == 0 {
            return Err(c.bad("bind", "port 0 is a port no ground station can know"));
        }
        Ok(a)
    }

    pub fn gcs_addr(&self, c: &Check) -> Result<SocketAddr, ScenarioError> {
        addr(c, "gcs", &self.gcs)
    }

    pub fn validate(&self, c: &Check) -> Result<(), ScenarioError> {
        self.bind_addr(c)?;
        self.gcs_addr(c)?;
        for (f, v) in [
            ("z_ref_min", self.z_ref_min),
            ("z_ref_max", self.z_ref_max),
            ("wrong_offset_m", self.wrong_offset_m),
        ] {
            c.finite(f, v)?;
        }
        if self.z_ref_min >= self.z_ref_max {
            return Err(c.bad(
                "z_ref_max",
                format!(
                    "must exceed z_ref_min = {}, got {}",
                    self.z_ref_min, self.z_ref_max
                ),
            ));
        }
        c.pos("intermittent_on_s", self.intermittent_on_s)?;
        c.pos("intermittent_off_s", self.intermittent_off_s)?;
        if !self.key_file.is_empty() {
            // its problem names the file, never the key
            crate::mavlink::wire::read_key(&self.key_file)
                .map_err(|e| c.bad("key_file", e.to_string()))?;
        }
        if self.system_id == 0 {
            return Err(c.bad("system_id", "0 is the broadcast id, not a vehicle's"));
        }
        Ok(())
    }
}

fn addr(c: &Check, f: &str, v: &str) -> Result<SocketAddr, ScenarioError> {
    v.parse()
        .map_err(|e| c.bad(f, format!("`{v}` is not an address:port ({e})")))
}
