//! Range/baro altimeter and IMU (eq. 13), with the shared 0.2 s altimeter
//! sample and its derivative that the fault detector sees (Section 4.2).

use crate::faults::{FaultEffect, FaultEffects, FaultInput, FaultModel};
use crate::rng::pcg;
use crate::rng::Pcg64;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SensorConfig {
    /// Standard deviation of Gaussian noise on the range reading [m]; 0 = none.
    pub range_noise_std: f64,
    /// Standard deviation of Gaussian noise on the IMU velocity [m/s]; 0 = none.
    pub imu_noise_std: f64,
    /// The range sensor's maximum range [m]: a reading at or past it means
    /// no echo (PX4's `max_distance`), flagged for its consumers to reject.
    /// Unset: no such rule.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_range: Option<f64>,
}

impl Default for SensorConfig {
    fn default() -> Self {
        Self {
            range_noise_std: 0.0,
            imu_noise_std: 0.0,
            max_range: None,
        }
    }
}

impl SensorConfig {
    pub fn validate(&self, c: &crate::check::Check) -> Result<(), crate::check::ScenarioError> {
        c.finite_nonneg("range_noise_std", self.range_noise_std)?;
        if let Some(m) = self.max_range {
            c.pos("max_range", m)?;
        }
        c.finite_nonneg("imu_noise_std", self.imu_noise_std)
    }
}

/// The shared altimeter sample, held between shared ticks.
#[derive(Clone, Copy, Debug, PartialEq, Default, Serialize, Deserialize)]
pub struct SharedAltimeter {
    /// y_r = z + δ [m].
    pub y_r: f64,
    /// (y_r − y_r,prev)/T_shared [m/s].
    pub dy_r: f64,
    /// y_i = ż from the IMU [m/s].
    pub y_i: f64,
    /// Tick at which it was sampled.
    pub tick: u64,
}

#[derive(Clone, Copy, Debug)]
pub struct SensorInput {
    pub tick: u64,
    /// True height and velocity at t_k.
    pub z: f64,
    pub v: f64,
    /// This tick carries a shared altimeter sample.
    pub shared_due: bool,
}

#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct SensorOutput {
    /// Range reading the inner loop sees, y = z + δ [m].
    pub y_range: f64,
    /// False while the sensor delivers nothing new (dropout).
    pub range_valid: bool,
    /// IMU velocity y_i [m/s].
    pub y_i: f64,
    /// The shared sample, present on shared ticks.
    pub shared: Option<SharedAltimeter>,
    /// The injected fault, for the log and for scoring detection.
    pub fault: FaultEffect,
    /// The fault on the IMU.
    pub imu_fault: FaultEffect,
}

pub struct Sensors {
    cfg: SensorConfig,
    pub(crate) faults: FaultModel,
    shared_period_s: f64,
    last_range: f64,
    last_y_i: f64,
    last_shared: Option<SharedAltimeter>,
    y_r_prev: f64,
    rng: Pcg64,
    range_noise: Option<Normal<f64>>,
    imu_noise: Option<Normal<f64>>,
}

/// The sensors' memory between ticks (the fault model's draws apart).
#[derive(Clone, Debug, PartialEq)]
pub struct SensorState {
    pub rng: Pcg64,
    pub last_range: f64,
    pub last_y_i: f64,
    pub y_r_prev: f64,
    pub last_shared: Option<SharedAltimeter>,
}

impl Sensors {
    pub fn state(&self) -> SensorState {
        SensorState {
            rng: self.rng.clone(),
            last_range: self.last_range,
            last_y_i: self.last_y_i,
            y_r_prev: self.y_r_prev,
            last_shared: self.last_shared,
        }
    }

    pub fn set_state(&mut self, s: SensorState) {
        self.rng = s.rng;
        self.last_range = s.last_range;
        self.last_y_i = s.last_y_i;
        self.y_r_prev = s.y_r_prev;
        self.last_shared = s.last_shared;
    }

    /// `z0` seeds the previous reading of the derivative (REFERENCE-MODEL.md).
    pub fn new(
        cfg: SensorConfig,
        faults: FaultModel,
        shared_period_s: f64,
        seed: u64,
        z0: f64,
    ) -> Self {
        let normal = |s: f64| (s > 0.0).then(|| Normal::new(0.0, s).expect("std checked positive"));
        Self {
            range_noise: normal(cfg.range_noise_std),
            imu_noise: normal(cfg.imu_noise_std),
            cfg,
            faults,
            shared_period_s,
            last_range: z0,
            last_y_i: 0.0,
            last_shared: None,
            y_r_prev: z0,
            rng: pcg(seed, 101),
        }
    }

    pub fn config(&self) -> &SensorConfig {
        &self.cfg
    }

    #[inline]
    pub fn step(&mut self, inp: SensorInput) -> SensorOutput {
        let mut fx = FaultEffects::default();
        self.faults.step_into(
            FaultInput {
                tick: inp.tick,
                z: inp.z,
                v: inp.v,
            },
            &mut fx,
        );
        let mut noise = 0.0;
        if let Some(n) = &self.range_noise {
            noise = n.sample(&mut self.rng);
        }
        let (y_range, range_valid) = reading(&fx.altimeter, |d| inp.z + d + noise, self.last_range);
        self.last_range = y_range;
        let mut y_i = inp.v;
        if let Some(n) = &self.imu_noise {
            y_i += n.sample(&mut self.rng);
        }
        // δ only where a fault acts, so that a clean −0.0 stays −0.0
        let d_i = fx.imu.delta;
        let (y_i, _) = reading(
            &fx.imu,
            |_| if d_i != 0.0 { y_i + d_i } else { y_i },
            self.last_y_i,
        );
        self.last_y_i = y_i;
        let shared = if inp.shared_due {
            let s = match (range_valid, self.last_shared) {
                // nothing new: hold the previous sample
                (false, Some(prev)) => prev,
                _ => {
                    let dy_r = (y_range - self.y_r_prev) / self.shared_period_s;
                    // a non-finite or no-echo reading has no derivative and
                    // is no base for the next one
                    let echo = self.cfg.max_range.is_none_or(|m| y_range < m);
                    if y_range.is_finite() && echo {
                        self.y_r_prev = y_range;
                    }
                    SharedAltimeter {
                        y_r: y_range,
                        dy_r,
                        y_i,
                        tick: inp.tick,
                    }
                }
            };
            self.last_shared = Some(s);
            Some(s)
        } else {
            None
        };
        SensorOutput {
            y_range,
            range_valid,
            y_i,
            shared,
            fault: fx.altimeter,
            imu_fault: fx.imu,
        }
    }
}

/// A reading under a fault: `clean(δ)` is the true value with δ and its
/// noise, `last` the reading held through a dropout. Returns it and whether
/// it is new.
fn reading(f: &FaultEffect, clean: impl FnOnce(f64) -> f64, last: f64) -> (f64, bool) {
    if f.dropout {
        (last, false)
    } else if let Some(v) = f.held() {
        (v, true)
    } else {
        (clean(f.delta), true)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::faults::SensorFault;
    use crate::rng::RngKind;

    #[test]
    fn shared_sample_and_its_derivative() {
        let f = crate::faults::tests::model(
            &[SensorFault::Step {
                start: 0.2,
                end: 1.0,
                magnitude: 0.1,
            }],
            RngKind::Pcg,
            0,
            0.01,
        );
        let mut s = Sensors::new(SensorConfig::default(), f, 0.2, 0, 1.0);
        let a = s
            .step(SensorInput {
                tick: 0,
                z: 1.0,
                v: 0.0,
                shared_due: true,
            })
            .shared
            .unwrap();
        assert_eq!((a.y_r, a.dy_r), (1.0, 0.0));
        let mid = s.step(SensorInput {
            tick: 1,
            z: 0.99,
            v: -1.0,
            shared_due: false,
        });
        assert!(mid.shared.is_none());
        assert_eq!(mid.y_range, 0.99);
        let b = s
            .step(SensorInput {
                tick: 20,
                z: 0.9,
                v: -0.5,
                shared_due: true,
            })
            .shared
            .unwrap();
        // y_r = 0.9 + 0.1; dy_r = (1.0 − 1.0)/0.2
        assert!((b.y_r - 1.0).abs() < 1e-15);
        assert!(b.dy_r.abs() < 1e-12);
        assert_eq!(b.y_i, -0.5);
        let c = s
            .step(SensorInput {
                tick: 40,
                z: 0.8,
                v: -0.5,
                shared_due: true,
            })
            .shared
            .unwrap();
        assert!((c.dy_r - (0.9 - 1.0) / 0.2).abs() < 1e-12);
    }

    #[test]
    fn dropout_holds_the_last_reading() {
        let f = crate::faults::tests::model(
            &[SensorFault::Dropout {
                start: 0.01,
                end: 0.05,
            }],
            RngKind::Pcg,
            0,
            0.01,
        );
        let mut s = Sensors::new(SensorConfig::default(), f, 0.2, 0, 1.0);
        s.step(SensorInput {
            tick: 0,
            z: 0.95,
            v: 0.0,
            shared_due: true,
        });
        let o = s.step(SensorInput {
            tick: 1,
            z: 0.5,
            v: 0.0,
            shared_due: false,
        });
        assert_eq!((o.y_range, o.range_valid), (0.95, false));
    }

    #[test]
    fn noise_is_seeded() {
        let cfg = SensorConfig {
            range_noise_std: 0.01,
            imu_noise_std: 0.0,
            max_range: None,
        };
        let run = |seed| {
            let f = crate::faults::tests::model(&[], RngKind::Pcg, seed, 0.01);
            let mut s = Sensors::new(cfg.clone(), f, 0.2, seed, 1.0);
            (0..50)
                .map(|k| {
                    s.step(SensorInput {
                        tick: k,
                        z: 1.0,
                        v: 0.0,
                        shared_due: false,
                    })
                    .y_range
                })
                .collect::<Vec<_>>()
        };
        assert_eq!(run(1), run(1));
        assert_ne!(run(1), run(2));
        let v = run(1);
        let sd = (v.iter().map(|y| (y - 1.0).powi(2)).sum::<f64>() / 50.0).sqrt();
        assert!(sd > 0.005 && sd < 0.02, "{sd}");
    }
}
