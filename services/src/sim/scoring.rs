//! Scoring a flight: the RMSE of z_ref − z over the metric window, and how
//! well the detector caught the injected faults.

use crate::fault_detection::AlarmEpisode;
use crate::scenario::Scenario;
use hoverguard_schemas::{AltimeterSample, FaultStatusSample, PlantTruth, SENSOR_RANGE_REJECT};
use serde::{Deserialize, Deserializer, Serialize};

/// How well the detector did in one flight. As JSON (a campaign shard's
/// per-seed detection) a NaN coverage is null, and reads back as NaN.
#[derive(Clone, Debug, PartialEq, Default, Serialize, Deserialize)]
pub struct Detection {
    /// Per fault burst: seconds from its onset to the first alarm, or None if missed.
    pub latency_s: Vec<Option<f64>>,
    /// Share of faulty ticks with the alarm on (NaN without faulty ticks).
    #[serde(deserialize_with = "nan_if_null")]
    pub coverage: f64,
    /// Alarm episodes that overlap no fault (plus grace) and begin after
    /// the start-up (`metric.startup_s`).
    pub false_alarm_episodes: usize,
    /// Those that begin during the start-up transient.
    pub false_alarm_episodes_startup: usize,
    pub alarm_episodes: usize,
    pub bursts: usize,
    /// Ticks whose range reading was non-finite, so rejected by the inner loop.
    pub rejected_readings: u64,
    /// Ticks whose fault status came from a rejected (non-finite) shared
    /// sample, with the alarm raised on it.
    pub rejected_shared_ticks: u64,
}

fn nan_if_null<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

/// What one tick contributes to the score, from the samples in force.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct TickScore {
    pub z: f64,
    pub fault_active: bool,
    pub alarm: bool,
    pub rejected_reading: bool,
    pub rejected_shared: bool,
}

impl TickScore {
    /// The one function by which the lockstep recorder and the launcher's
    /// monitor score a tick.
    pub fn of(x: &PlantTruth, a: &AltimeterSample, st: &FaultStatusSample) -> Self {
        Self {
            z: x.z,
            fault_active: a.fault_active != 0,
            alarm: st.fault != 0,
            rejected_reading: a.flags & SENSOR_RANGE_REJECT != 0,
            rejected_shared: st.rejected != 0,
        }
    }
}

/// Scores a flight tick by tick: RMSE over the metric window and the
/// detector against the injected faults. Used by the lockstep run and by the
/// launcher, so both score alike.
pub struct Scorer {
    tick_s: f64,
    z_ref: f64,
    from: u64,
    to: u64,
    sq: f64,
    n: u64,
    bursts: Vec<(u64, u64)>,
    burst_open: Option<(u64, u64)>,
    faulty_ticks: u64,
    covered_ticks: u64,
    grace_ticks: u64,
    hold_ticks: u64,
    rejected_readings: u64,
    rejected_shared_ticks: u64,
    startup_ticks: u64,
    /// Whether flagged readings are rejected (`mitigation.reject_invalid`):
    /// off, they are used, and none counts as rejected.
    reject: bool,
}

impl Scorer {
    pub fn new(s: &Scenario) -> Self {
        let tick_s = s.tick_s();
        let round = |t: f64| (t / tick_s).round() as u64;
        Self {
            tick_s,
            z_ref: s.outer.z_ref,
            from: round(s.metric.rmse_from_s),
            to: round(s.metric.rmse_to_s),
            sq: 0.0,
            n: 0,
            bursts: Vec::with_capacity(16),
            burst_open: None,
            faulty_ticks: 0,
            covered_ticks: 0,
            grace_ticks: round(s.metric.detection_grace_s),
            // an alarm decided on an outer tick holds until the next one
            hold_ticks: s.outer_period_ns.div_ceil(s.tick_ns).saturating_sub(1),
            rejected_readings: 0,
            rejected_shared_ticks: 0,
            startup_ticks: round(s.metric.startup_s),
            reject: s.mitigation.reject_invalid,
        }
    }

    /// Tick k: true height, whether a fault is injected, whether the alarm
    /// is on, and what was rejected.
    #[inline]
    pub fn push(&mut self, k: u64, t: TickScore) {
        let TickScore {
            z,
            fault_active,
            alarm,
            ..
        } = t;
        self.rejected_readings += (self.reject && t.rejected_reading) as u64;
        self.rejected_shared_ticks += t.rejected_shared as u64;
        if k >= self.from && k <= self.to {
            let e = self.z_ref - z;
            self.sq += e * e;
            self.n += 1;
        }
        if fault_active {
            self.faulty_ticks += 1;
            self.covered_ticks += alarm as u64;
            match &mut self.burst_open {
                Some(bu) => bu.1 = k,
                None => self.burst_open = Some((k, k)),
            }
        } else if let Some(bu) = self.burst_open.take() {
            self.bursts.push(bu);
        }
    }

    /// RMSE and detection, given the detector's alarm episodes.
    pub fn finish(&mut self, episodes: &[AlarmEpisode]) -> (f64, Detection) {
        if let Some(b) = self.burst_open.take() {
            self.bursts.push(b);
        }
        let held: Vec<(u64, u64)> = episodes
            .iter()
            .map(|e| (e.first, e.last + self.hold_ticks))
            .collect();
        let grace = self.grace_ticks;
        let latency_s = self
            .bursts
            .iter()
            .map(|&(first, last)| {
                held.iter()
                    .filter(|&&(a, b)| b >= first && a <= last + grace)
                    .map(|&(a, _)| a.max(first))
                    .min()
                    .map(|t| (t - first) as f64 * self.tick_s)
            })
            .collect();
        let false_starts: Vec<u64> = held
            .iter()
            .filter(|&&(a, b)| !self.bursts.iter().any(|&(f, l)| b >= f && a <= l + grace))
            .map(|&(a, _)| a)
            .collect();
        let startup = false_starts
            .iter()
            .filter(|&&a| a < self.startup_ticks)
            .count();
        let detection = Detection {
            latency_s,
            coverage: if self.faulty_ticks > 0 {
                self.covered_ticks as f64 / self.faulty_ticks as f64
            } else {
                f64::NAN
            },
            false_alarm_episodes: false_starts.len() - startup,
            false_alarm_episodes_startup: startup,
            alarm_episodes: episodes.len(),
            bursts: self.bursts.len(),
            rejected_readings: self.rejected_readings,
            rejected_shared_ticks: self.rejected_shared_ticks,
        };
        ((self.sq / self.n.max(1) as f64).sqrt(), detection)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_scorer_counts_rmse_latency_coverage_and_false_alarms() {
        let s = Scenario::load("paper-sim").unwrap(); // RMSE over [5, 30] s, grace 0.4 s, outer 50 ms
        let mut sc = Scorer::new(&s);
        let z_ref = s.outer.z_ref;
        for k in 0..=3000u64 {
            let z = if (1000..1100).contains(&k) {
                z_ref - 0.1
            } else {
                z_ref
            };
            let burst_a = (600..700).contains(&k); // alarmed from 610
            let burst_b = (1500..1550).contains(&k); // missed
            sc.push(
                k,
                TickScore {
                    z,
                    fault_active: burst_a || burst_b,
                    alarm: burst_a && k >= 610,
                    ..Default::default()
                },
            );
        }
        let episodes = [
            // the start-up transient: before metric.startup_s = 1 s
            AlarmEpisode {
                first: 41,
                last: 60,
            },
            AlarmEpisode {
                first: 610,
                last: 690,
            },
            AlarmEpisode {
                first: 2000,
                last: 2010,
            },
        ];
        let (rmse, d) = sc.finish(&episodes);
        // 100 ticks 0.1 m off among the 2501 ticks of [5, 30] s
        assert!(
            (rmse - (100.0 * 0.01 / 2501.0f64).sqrt()).abs() < 1e-15,
            "{rmse}"
        );
        assert_eq!(d.bursts, 2);
        assert_eq!(d.latency_s.len(), 2);
        assert!(
            (d.latency_s[0].unwrap() - 0.10).abs() < 1e-12,
            "{:?}",
            d.latency_s
        );
        assert_eq!(d.latency_s[1], None, "burst B was never alarmed");
        assert!((d.coverage - 90.0 / 150.0).abs() < 1e-12, "{}", d.coverage);
        assert_eq!(
            (
                d.alarm_episodes,
                d.false_alarm_episodes,
                d.false_alarm_episodes_startup
            ),
            (3, 1, 1)
        );
        // an alarm within the grace after a burst's end is not a false alarm
        let mut sc = Scorer::new(&s);
        for k in 0..=3000u64 {
            sc.push(
                k,
                TickScore {
                    z: z_ref,
                    fault_active: (600..700).contains(&k),
                    ..Default::default()
                },
            );
        }
        let (_, d) = sc.finish(&[AlarmEpisode {
            first: 699 + 30,
            last: 699 + 35,
        }]);
        assert_eq!(d.false_alarm_episodes, 0);
        assert!(
            (d.latency_s[0].unwrap() - 1.29).abs() < 1e-12,
            "{:?}",
            d.latency_s
        );
    }
}
