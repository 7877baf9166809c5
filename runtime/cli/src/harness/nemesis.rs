//! The nemesis of `runtime chaos`: a seed's fault schedule, every level
//! (sensor, transport, process, CPU) drawn from the seed alone, within the
//! scenario's limits and the restart policy's window.

use hoverguard_services::faults::{
    CpuFault, Fault, FaultSpec, GarbageValues, ProcessFault, SensorFault, Target, TransportFault,
};
use hoverguard_services::rng::draw;

/// Draws in [0, 1) from the seed alone, one stream per use.
struct Draws {
    seed: u64,
    n: u64,
}

impl Draws {
    fn u(&mut self) -> f64 {
        self.n += 1;
        draw(self.seed, 0xC4A0_5000, self.n, 7)
    }
    fn range(&mut self, a: f64, b: f64) -> f64 {
        a + (b - a) * self.u()
    }
    fn pick<'a, T>(&mut self, xs: &'a [T]) -> &'a T {
        &xs[((self.u() * xs.len() as f64) as usize).min(xs.len() - 1)]
    }
}

pub(super) const SERVICES: [&str; 5] = [
    "plant",
    "sensors",
    "slam_bridge",
    "fault_detection",
    "ftc_control",
];

fn r3(x: f64) -> f64 {
    (x * 1000.0).round() / 1000.0
}

/// The fault schedule of a seed: a new fault every 0.4–1.6 s (mean 1 s) at
/// rate 1, from t = 2 s to a second before the end. Sensor faults first (a
/// scenario holds at most eight: two bursts entries, which take any number
/// of windows, and one each of six other kinds), then
/// the rest. Kills, exits and hangs keep the restart policy's window: at most
/// three per service a minute, 1.5 s apart on one service, 0.5 s apart in all.
pub fn schedule(seed: u64, duration_s: f64, rate: f64, fifo: bool) -> Vec<Fault> {
    let mut s = Schedule {
        d: Draws { seed, n: 0 },
        up: Vec::new(),
        down: Vec::new(),
        sensor: Vec::new(),
        rest: Vec::new(),
        proc_times: Vec::new(),
        hog_free_at: 0.0,
        end: duration_s - 1.0,
    };
    let mut t = 2.0;
    while t < s.end {
        let level = s.d.u();
        if level < 0.4 {
            s.sensor_level(t);
        } else if level < 0.7 {
            s.transport_level(t);
        } else if level < 0.9 {
            s.process_level(t);
        } else if t >= s.hog_free_at {
            s.cpu_level(t, fifo);
        }
        t += s.d.range(0.4, 1.6) / rate;
    }
    s.finish()
}

/// A schedule being drawn: the windows of the two bursts entries, the
/// other sensor faults, the rest, and what keeps the restart policy's and
/// the hogs' spacing.
struct Schedule {
    d: Draws,
    up: Vec<[f64; 2]>,
    down: Vec<[f64; 2]>,
    sensor: Vec<Fault>,
    rest: Vec<Fault>,
    proc_times: Vec<(f64, &'static str)>,
    hog_free_at: f64,
    end: f64,
}

fn fault(spec: impl Into<FaultSpec>, target: Target, probability: Option<f64>) -> Fault {
    Fault {
        target,
        probability,
        spec: spec.into(),
    }
}

impl Schedule {
    /// A window from `t` lasting a draw in [a, b] s, cut at the end.
    fn window(&mut self, t: f64, a: f64, b: f64) -> (f64, f64) {
        (r3(t), r3((t + self.d.range(a, b)).min(self.end)))
    }

    fn sensor_level(&mut self, t: f64) {
        let kind = *self.d.pick(&[
            "bursts", "bursts", "down", "ramp", "step", "garbage", "spikes", "drift", "tracking",
        ]);
        let taken = |s: &[Fault], k: &str| s.iter().any(|x| x.spec.kind() == k);
        // a kind already in the list (one entry each) becomes a burst
        let kind = match kind {
            "ramp" if taken(&self.sensor, "ramp") => "bursts",
            "step" if taken(&self.sensor, "step") => "down",
            "garbage" if taken(&self.sensor, "garbage") => "bursts",
            "spikes" if taken(&self.sensor, "spikes") => "bursts",
            "drift" if taken(&self.sensor, "drift") => "down",
            "tracking" if taken(&self.sensor, "tracking_loss") => "down",
            k => k,
        };
        let f = match kind {
            "bursts" => {
                let (a, b) = self.window(t, 0.5, 2.0);
                return self.up.push([a, b]);
            }
            "down" => {
                let (a, b) = self.window(t, 0.5, 2.0);
                return self.down.push([a, b]);
            }
            "ramp" => {
                let (start, end) = self.window(t, 2.0, 4.0);
                let rate = r3(self.d.range(0.02, 0.05));
                fault(
                    SensorFault::Ramp { start, end, rate },
                    Target::Altimeter,
                    None,
                )
            }
            "step" => {
                let (start, end) = self.window(t, 1.0, 3.0);
                let sign = if self.d.u() < 0.5 { -1.0 } else { 1.0 };
                let magnitude = r3(sign * self.d.range(0.05, 0.15));
                let spec = SensorFault::Step {
                    start,
                    end,
                    magnitude,
                };
                fault(spec, Target::Altimeter, None)
            }
            "garbage" => {
                let (start, end) = self.window(t, 0.5, 1.5);
                let spec = SensorFault::Garbage {
                    start,
                    end,
                    values: GarbageValues::NonFinite,
                    range: None,
                };
                fault(spec, Target::Altimeter, Some(0.2))
            }
            "spikes" => {
                let (start, end) = self.window(t, 1.0, 3.0);
                let spec = SensorFault::Spikes {
                    start,
                    end,
                    max_range: 3.0,
                };
                fault(spec, Target::Altimeter, Some(0.1))
            }
            "drift" => {
                let (start, end) = self.window(t, 2.0, 4.0);
                let rate = r3(self.d.range(0.01, 0.03));
                let spec = SensorFault::Drift {
                    start,
                    end,
                    rate,
                    sigma: 0.005,
                };
                fault(spec, Target::Altimeter, None)
            }
            _ => {
                let (start, end) = self.window(t, 0.2, 0.8);
                fault(
                    SensorFault::TrackingLoss { start, end },
                    Target::Vision,
                    None,
                )
            }
        };
        self.sensor.push(f);
    }

    fn transport_level(&mut self, t: f64) {
        let (start, end) = self.window(t, 0.5, 2.0);
        let (spec, stream, p) = match *self.d.pick(&[0, 1, 2, 3, 4, 5, 6]) {
            0 => (
                TransportFault::Drop { start, end },
                "pose",
                Some(r3(self.d.range(0.1, 0.3))),
            ),
            1 => (
                TransportFault::Delay {
                    start,
                    end,
                    delay_ms: 30.0,
                    jitter_ms: 10.0,
                },
                "altimeter",
                None,
            ),
            2 => (
                TransportFault::Corrupt {
                    start,
                    end,
                    bits: 3,
                },
                "thrust",
                Some(0.1),
            ),
            3 => (
                TransportFault::Corrupt {
                    start,
                    end,
                    bits: 1,
                },
                "altimeter",
                Some(0.1),
            ),
            4 => (TransportFault::Stale { start, end }, "v_ref", Some(0.2)),
            5 => (
                TransportFault::Duplicate { start, end },
                "fault_status",
                Some(0.3),
            ),
            _ => (
                TransportFault::Reorder { start, end },
                "altimeter",
                Some(0.1),
            ),
        };
        self.rest
            .push(fault(spec, Target::Stream(stream.into()), p));
    }

    /// Within the restart policy's window.
    fn process_level(&mut self, t: f64) {
        let svc = *self.d.pick(&SERVICES);
        let recent = self
            .proc_times
            .iter()
            .filter(|(x, s)| *s == svc && t - x < 60.0)
            .count();
        let near = self
            .proc_times
            .iter()
            .any(|(x, s)| t - x < 0.5 || (*s == svc && t - x < 1.5));
        let kind = self.d.u();
        let spec = if kind >= 0.25 && recent < 3 && !near {
            let at = r3(t);
            self.proc_times.push((t, svc));
            if kind < 0.6 {
                ProcessFault::Kill { at }
            } else if kind < 0.8 {
                ProcessFault::Exit { at, code: 1 }
            } else {
                ProcessFault::Hang { at }
            }
        } else {
            // a stall shorter than the stall threshold is ridden through
            let (start, end) = (r3(t), r3(t + self.d.range(0.05, 0.3)));
            ProcessFault::Stall { start, end }
        };
        self.rest
            .push(fault(spec, Target::Service(svc.into()), None));
    }

    /// One hog at a time, under the loops' priorities.
    fn cpu_level(&mut self, t: f64, fifo: bool) {
        let (start, end) = self.window(t, 0.3, 1.0);
        self.hog_free_at = end + 0.5;
        let spec = CpuFault::CpuHog {
            start,
            end,
            cpu: None,
            priority: fifo.then_some(50),
        };
        self.rest.push(fault(spec, Target::Cpu, None));
    }

    fn finish(self) -> Vec<Fault> {
        let mut out = Vec::new();
        for (ws, lo, hi) in [(self.up, 0.01, 0.2), (self.down, -0.2, -0.01)] {
            if !ws.is_empty() {
                let spec = SensorFault::UniformBursts {
                    lo,
                    hi,
                    redraw_s: 0.2,
                    windows: ws,
                    include_end: true,
                };
                out.push(fault(spec, Target::Altimeter, None));
            }
        }
        out.extend(self.sensor);
        out.extend(self.rest);
        out
    }
}

/// The faults of a schedule, one per window (a burst window is one fault).
pub(super) fn count(faults: &[Fault]) -> usize {
    faults.iter().map(|f| f.spec.intervals().len()).sum()
}
