//! Each sensor fault kind's state on a tick grid, and its step: the effect
//! it adds at tick k.

use super::effect::FaultEffect;
use super::sensor::{GarbageValues, SensorFault};
use crate::rng::{Pcg64, Uniform};

/// The state of one fault's random draws: the tick of its next event, the
/// value in force, its generator's words, and its probability gate's (zero
/// where a fault has none).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct DrawState {
    pub next: u64,
    pub value: f64,
    pub gen: [u64; 4],
    pub gate: [u64; 4],
}

pub(crate) fn gen_words(g: &Uniform) -> [u64; 4] {
    match g {
        Uniform::Simulink(g) => [g.state() as u64, 0, 0, 0],
        Uniform::Pcg(g) => g.words(),
    }
}

pub(crate) fn set_gen(g: &mut Uniform, w: [u64; 4]) {
    match g {
        Uniform::Simulink(g) => g.set_state(w[0] as u32),
        Uniform::Pcg(g) => *g = Pcg64::from_words(w),
    }
}

#[derive(Clone, Debug)]
pub(crate) struct Window {
    first: u64,
    last: u64,
}

impl Window {
    fn new(start: f64, end: f64, include_end: bool, tick_s: f64) -> Self {
        let first = (start / tick_s - 1e-9).ceil().max(0.0) as u64;
        let last_f = (end / tick_s + 1e-9).floor();
        let last = if include_end || (last_f * tick_s - end).abs() > 1e-9 * tick_s.max(1.0) {
            last_f
        } else {
            last_f - 1.0
        };
        Self {
            first,
            last: last.max(-1.0) as u64,
        }
    }
    #[inline]
    fn contains(&self, k: u64) -> bool {
        k >= self.first && k <= self.last
    }
}

/// A redrawn uniform: draw j serves ticks j·n … j·n + n − 1.
#[derive(Clone, Debug)]
pub(crate) struct Redraw {
    ticks: u64,
    /// First tick that needs the next draw.
    next: u64,
    value: f64,
    gen: Uniform,
}

impl Redraw {
    fn new(redraw_s: f64, tick_s: f64, gen: Uniform) -> Self {
        Self {
            ticks: ((redraw_s / tick_s).round() as u64).max(1),
            next: 0,
            value: 0.0,
            gen,
        }
    }
    #[inline]
    fn at(&mut self, k: u64) -> f64 {
        // draws advance with time from t = 0, one per period, used or not
        while k >= self.next {
            self.value = self.gen.next_f64();
            self.next += self.ticks;
        }
        self.value
    }
}

impl Window {
    /// The first tick from `k` on inside the window (u64::MAX: none).
    pub(crate) fn next_open(&self, k: u64) -> u64 {
        if k > self.last || self.first > self.last {
            u64::MAX
        } else {
            k.max(self.first)
        }
    }
}

/// A sensor fault laid on the tick grid, with its state.
#[derive(Clone, Debug)]
pub(crate) enum Active {
    Bursts {
        lo: f64,
        hi: f64,
        windows: Vec<Window>,
        draw: Redraw,
    },
    Step {
        w: Window,
        magnitude: f64,
    },
    Ramp {
        w: Window,
        start: f64,
        rate: f64,
    },
    Stuck {
        w: Window,
        value: f64,
    },
    Dropout {
        w: Window,
    },
    Garbage {
        w: Window,
        values: GarbageValues,
        range: [f64; 2],
        gen: Uniform,
    },
    Wrong {
        w: Window,
        offset: f64,
        scale: f64,
    },
    Spikes {
        w: Window,
        max_range: f64,
    },
    Drift {
        w: Window,
        rate: f64,
        sigma: f64,
        /// √tick_s, the Wiener step's scale, computed once
        sqrt_tick_s: f64,
        bias: f64,
        gen: Uniform,
    },
    Intermittent {
        w: Window,
        mean_on_ticks: f64,
        mean_off_ticks: f64,
        /// In an outage.
        off: bool,
        /// The tick of the next toggle.
        next: u64,
        gen: Uniform,
    },
    Ground {
        w: Window,
        below_z: f64,
        gain: f64,
        exponent: f64,
        jitter_lo: f64,
        draw: Redraw,
    },
}

impl Active {
    pub(crate) fn new(s: &SensorFault, gen: Uniform, tick_s: f64) -> Self {
        let w = |a: f64, b: f64| Window::new(a, b, true, tick_s);
        match s {
            SensorFault::UniformBursts {
                lo,
                hi,
                redraw_s,
                windows,
                include_end,
            } => Active::Bursts {
                lo: *lo,
                hi: *hi,
                windows: windows
                    .iter()
                    .map(|[a, b]| Window::new(*a, *b, *include_end, tick_s))
                    .collect(),
                draw: Redraw::new(*redraw_s, tick_s, gen),
            },
            SensorFault::Step {
                start,
                end,
                magnitude,
            } => Active::Step {
                w: w(*start, *end),
                magnitude: *magnitude,
            },
            SensorFault::Ramp { start, end, rate } => Active::Ramp {
                w: w(*start, *end),
                start: *start,
                rate: *rate,
            },
            SensorFault::StuckAt { start, end, value } => Active::Stuck {
                w: w(*start, *end),
                value: *value,
            },
            SensorFault::Dropout { start, end } | SensorFault::TrackingLoss { start, end } => {
                Active::Dropout { w: w(*start, *end) }
            }
            SensorFault::Garbage {
                start,
                end,
                values,
                range,
            } => Active::Garbage {
                w: w(*start, *end),
                values: *values,
                range: range.unwrap_or([0.0, 0.0]),
                gen,
            },
            SensorFault::Wrong {
                start,
                end,
                offset,
                scale,
            } => Active::Wrong {
                w: w(*start, *end),
                offset: *offset,
                scale: *scale,
            },
            SensorFault::Spikes {
                start,
                end,
                max_range,
            } => Active::Spikes {
                w: w(*start, *end),
                max_range: *max_range,
            },
            SensorFault::Drift {
                start,
                end,
                rate,
                sigma,
            } => Active::Drift {
                w: w(*start, *end),
                rate: *rate,
                sigma: *sigma,
                sqrt_tick_s: tick_s.sqrt(),
                bias: 0.0,
                gen,
            },
            SensorFault::Intermittent {
                start,
                end,
                mean_on_s,
                mean_off_s,
            } => {
                let w = w(*start, *end);
                Active::Intermittent {
                    next: w.first,
                    w,
                    mean_on_ticks: mean_on_s / tick_s,
                    mean_off_ticks: mean_off_s / tick_s,
                    off: false,
                    gen,
                }
            }
            SensorFault::GroundEffect {
                start,
                end,
                below_z,
                gain,
                exponent,
                redraw_s,
                jitter_lo,
            } => Active::Ground {
                w: w(*start, *end),
                below_z: *below_z,
                gain: *gain,
                exponent: *exponent,
                jitter_lo: *jitter_lo,
                draw: Redraw::new(*redraw_s, tick_s, gen),
            },
        }
    }

    /// Writes the state of its draws into `o`.
    pub(crate) fn save(&self, o: &mut DrawState) {
        match self {
            Active::Bursts { draw, .. } | Active::Ground { draw, .. } => {
                (o.next, o.value, o.gen) = (draw.next, draw.value, gen_words(&draw.gen))
            }
            Active::Garbage { gen, .. } => o.gen = gen_words(gen),
            Active::Drift { bias, gen, .. } => (o.value, o.gen) = (*bias, gen_words(gen)),
            Active::Intermittent { off, next, gen, .. } => {
                (o.next, o.value, o.gen) = (*next, *off as u8 as f64, gen_words(gen))
            }
            _ => {}
        }
    }

    /// Takes the state of its draws from what [`Active::save`] wrote.
    pub(crate) fn restore(&mut self, s: &DrawState) {
        match self {
            Active::Bursts { draw, .. } | Active::Ground { draw, .. } => {
                draw.next = s.next;
                draw.value = s.value;
                set_gen(&mut draw.gen, s.gen);
            }
            Active::Garbage { gen, .. } => set_gen(gen, s.gen),
            Active::Drift { bias, gen, .. } => {
                *bias = s.value;
                set_gen(gen, s.gen);
            }
            Active::Intermittent { off, next, gen, .. } => {
                *next = s.next;
                *off = s.value != 0.0;
                set_gen(gen, s.gen);
            }
            _ => {}
        }
    }

    /// The first tick from `k` on at which this fault may act or must step;
    /// before it, it has no effect and changes no state. A redrawn uniform
    /// (bursts, ground effect) catches its draws up when next read, so its
    /// values stay those of one draw a period from t = 0. The faults that
    /// draw or integrate every tick step every tick.
    pub(crate) fn quiet_from(&self, k: u64) -> u64 {
        match self {
            Active::Bursts { windows, .. } => windows
                .iter()
                .map(|w| w.next_open(k))
                .min()
                .unwrap_or(u64::MAX),
            Active::Step { w, .. }
            | Active::Ramp { w, .. }
            | Active::Stuck { w, .. }
            | Active::Dropout { w }
            | Active::Wrong { w, .. }
            | Active::Spikes { w, .. }
            | Active::Ground { w, .. } => w.next_open(k),
            Active::Garbage { w, values, .. } => match values {
                GarbageValues::NonFinite | GarbageValues::Random => k,
                _ => w.next_open(k),
            },
            Active::Drift { .. } | Active::Intermittent { .. } => k,
        }
    }

    /// Adds this fault's effect at tick `k` on a reading of true value `x`
    /// (`z` the height, for the ground effect); `gated` is its probability
    /// gate's verdict for this tick.
    #[inline]
    pub(crate) fn apply(
        &mut self,
        k: u64,
        x: f64,
        z: f64,
        tick_s: f64,
        gated: bool,
        out: &mut FaultEffect,
    ) {
        match self {
            Active::Bursts {
                lo,
                hi,
                windows,
                draw,
            } => {
                if gated && windows.iter().any(|w| w.contains(k)) {
                    out.delta += *lo + (*hi - *lo) * draw.at(k);
                }
            }
            Active::Step { w, magnitude } => {
                if gated && w.contains(k) {
                    out.delta += *magnitude;
                }
            }
            Active::Ramp { w, start, rate } => {
                if gated && w.contains(k) {
                    out.delta += *rate * (k as f64 * tick_s - *start);
                }
            }
            Active::Stuck { w, value } => {
                if gated && w.contains(k) {
                    out.set_stuck(*value);
                }
            }
            Active::Dropout { w } => {
                if gated && w.contains(k) {
                    out.dropout = true;
                }
            }
            Active::Garbage { .. } => self.garbage(k, gated, out),
            Active::Wrong { w, offset, scale } => {
                if gated && w.contains(k) {
                    // y = scale·x + offset, as an additive δ
                    out.delta += (*scale - 1.0) * x + *offset;
                }
            }
            Active::Spikes { w, max_range } => {
                if gated && w.contains(k) {
                    out.set_replace(*max_range);
                }
            }
            Active::Drift { .. } => self.drift(k, tick_s, gated, out),
            Active::Intermittent { .. } => self.intermittent(k, gated, out),
            Active::Ground {
                w,
                below_z,
                gain,
                exponent,
                jitter_lo,
                draw,
            } => {
                if gated && w.contains(k) && z < *below_z {
                    let u = draw.at(k);
                    let depth = ((*below_z - z) / *below_z).clamp(0.0, 1.0);
                    let scale = *jitter_lo + (1.0 - *jitter_lo) * u;
                    out.delta += *gain * depth.powf(*exponent) * scale;
                }
            }
        }
    }

    #[inline]
    fn garbage(&mut self, k: u64, gated: bool, out: &mut FaultEffect) {
        let Active::Garbage {
            w,
            values,
            range,
            gen,
        } = self
        else {
            return;
        };
        // one draw a tick from t = 0 where the values are drawn
        let u = match values {
            GarbageValues::NonFinite | GarbageValues::Random => gen.next_f64(),
            _ => 0.0,
        };
        if gated && w.contains(k) {
            out.set_replace(match values {
                GarbageValues::Nan => f64::NAN,
                GarbageValues::Inf => f64::INFINITY,
                GarbageValues::NegInf => f64::NEG_INFINITY,
                GarbageValues::NonFinite => {
                    [f64::NAN, f64::INFINITY, f64::NEG_INFINITY][((u * 3.0) as usize).min(2)]
                }
                GarbageValues::Random => range[0] + (range[1] - range[0]) * u,
            });
        }
    }

    #[inline]
    fn drift(&mut self, k: u64, tick_s: f64, gated: bool, out: &mut FaultEffect) {
        let Active::Drift {
            w,
            rate,
            sigma,
            sqrt_tick_s,
            bias,
            gen,
        } = self
        else {
            return;
        };
        // a Gaussian step by Box–Muller, two draws a tick from t = 0
        let n = if *sigma > 0.0 {
            let (u1, u2) = (gen.next_f64(), gen.next_f64());
            (-2.0 * (1.0 - u1).ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
        } else {
            0.0
        };
        if w.contains(k) {
            *bias += *rate * tick_s + *sigma * *sqrt_tick_s * n;
            if gated {
                out.delta += *bias;
            }
        } else {
            *bias = 0.0;
        }
    }

    #[inline]
    fn intermittent(&mut self, k: u64, gated: bool, out: &mut FaultEffect) {
        let Active::Intermittent {
            w,
            mean_on_ticks,
            mean_off_ticks,
            off,
            next,
            gen,
        } = self
        else {
            return;
        };
        if !w.contains(k) {
            *off = false;
            return;
        }
        // toggles at exponential times, drawn as each phase begins
        while k >= *next {
            *off = !*off;
            let mean = if *off {
                *mean_off_ticks
            } else {
                *mean_on_ticks
            };
            let u = gen.next_f64();
            *next += ((-(1.0 - u).ln() * mean).round() as u64).max(1);
        }
        if gated && *off {
            out.dropout = true;
        }
    }
}
