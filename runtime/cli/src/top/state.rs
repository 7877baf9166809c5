//! What `runtime top` shows of a flight, as plain data: filled from the
//! samples and files any client reads, drawn by `view`.

use std::collections::VecDeque;

/// One loop's row.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct LoopRow {
    pub name: String,
    pub service: String,
    pub period_ms: f64,
    pub jobs: u64,
    pub misses: u64,
    pub lateness_p50_ns: u64,
    pub lateness_p99_ns: u64,
    pub exec_p99_ns: u64,
    pub last_tick: u64,
    pub waiting: bool,
    /// Restarts of its service (`restarted` events).
    pub restarts: u64,
    /// Since its last heartbeat [ms]; `None` before the first.
    pub beat_age_ms: Option<f64>,
}

#[derive(Clone, Debug, Default)]
pub struct TopState {
    pub run: String,
    pub scenario: String,
    pub law: String,
    pub attached: bool,
    pub flight_s: f64,
    pub duration_s: f64,
    pub mode: String,
    /// The detector's alarm as last published, and its J_eval (eq. 16).
    pub alarm: bool,
    pub j_eval: f64,
    /// Alarms raised so far (`alarm` events).
    pub alarms: u64,
    pub loops: Vec<LoopRow>,
    /// (stream, age of its last sample [ms]).
    pub streams: Vec<(String, Option<f64>)>,
    /// The last lines of `events.jsonl`, short.
    pub events: VecDeque<String>,
    /// (flight time [s], z [m]) of the last `Z_WINDOW_S`.
    pub z: VecDeque<(f64, f64)>,
    pub z_ref: f64,
    /// Set once the flight's keeper is gone.
    pub over: bool,
}

/// The events shown.
pub const EVENTS_SHOWN: usize = 8;
/// The z plot's window [s].
pub const Z_WINDOW_S: f64 = 10.0;

impl TopState {
    /// One z sample at flight time `t`; older than the window drop out.
    pub fn push_z(&mut self, t: f64, z: f64) {
        if self.z.back().is_some_and(|(t0, _)| t <= *t0) {
            return;
        }
        self.z.push_back((t, z));
        while self.z.front().is_some_and(|(t0, _)| *t0 < t - Z_WINDOW_S) {
            self.z.pop_front();
        }
    }

    /// One line of `events.jsonl`, shortened, and what it counts.
    pub fn push_event(&mut self, line: &str) {
        let Ok(v) = serde_json::from_str::<serde_json::Value>(line) else {
            return;
        };
        let kind = v["event"].as_str().unwrap_or("?").to_string();
        if kind == "restarted" {
            if let Some(svc) = v["service"].as_str() {
                for l in self.loops.iter_mut().filter(|l| l.service == svc) {
                    l.restarts += 1;
                }
            }
        }
        if kind == "alarm" && v["state"] == "raised" {
            self.alarms += 1;
        }
        let mut short = format!("{:>8.3} s  {kind}", v["flight_s"].as_f64().unwrap_or(0.0));
        for k in ["service", "state", "mode", "how", "why"] {
            if let Some(s) = v[k].as_str() {
                short.push_str(&format!(" {k}={s}"));
            }
        }
        self.events.push_back(short);
        while self.events.len() > EVENTS_SHOWN {
            self.events.pop_front();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn events_count_restarts_per_service_and_raised_alarms() {
        let mut s = TopState {
            loops: vec![
                LoopRow {
                    name: "inner".into(),
                    service: "ftc_control".into(),
                    ..Default::default()
                },
                LoopRow {
                    name: "plant".into(),
                    service: "plant".into(),
                    ..Default::default()
                },
            ],
            ..Default::default()
        };
        s.push_event(r#"{"event":"restarted","service":"ftc_control","flight_s":1.5}"#);
        s.push_event(r#"{"event":"alarm","state":"raised","flight_s":2.0}"#);
        s.push_event(r#"{"event":"alarm","state":"cleared","flight_s":2.5}"#);
        s.push_event("not json");
        assert_eq!((s.loops[0].restarts, s.loops[1].restarts), (1, 0));
        assert_eq!(s.alarms, 1);
        assert_eq!(s.events.len(), 3);
        assert!(s.events[0].contains("restarted service=ftc_control"));
        for i in 0..20 {
            s.push_event(&format!(r#"{{"event":"e{i}","flight_s":3}}"#));
        }
        assert_eq!(s.events.len(), EVENTS_SHOWN);
        assert!(s.events.back().unwrap().contains("e19"));
    }

    #[test]
    fn the_z_window_keeps_the_last_ten_seconds_in_order() {
        let mut s = TopState::default();
        for k in 0..2000 {
            s.push_z(k as f64 / 100.0, 1.0);
        }
        s.push_z(5.0, 2.0); // older than the newest: dropped
        assert_eq!(s.z.back(), Some(&(1999.0 / 100.0, 1.0)));
        assert!(s.z.front().unwrap().0 >= 19.99 - Z_WINDOW_S);
        // 10 s of 10 ms samples, both ends in (to rounding)
        assert!((1000..=1001).contains(&s.z.len()), "{}", s.z.len());
    }
}
