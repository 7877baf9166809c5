//! The supervisor's monitor: every stream of the trace by tick, the
//! heartbeat of every loop, and the trace rebuilt from them with the same
//! row function as the lockstep recorder, streamed to `trace.csv` as the
//! flight goes. It reads the keeper's spool, from the flight's start, so a
//! supervisor that adopts a flight rebuilds what an unbroken one had.

use crate::flight_mcap::{FlightMcap, Sink};
use anyhow::{anyhow, Context, Result};
use hoverguard_runtime::spool::SpoolReader;
use hoverguard_runtime::tick_in_force;
use hoverguard_runtime::transport::{Subscriber, Transport};
use hoverguard_runtime::Schedule;
use hoverguard_schemas::{
    AltimeterSample, FaultStatusSample, ImuSample, LoopStats, PlantTruth, Sample, ThrustCommand,
    VelocityReference, VisionPose, SCHEMA_VERSION,
};
use hoverguard_services::fault_detection::EpisodeTracker;
use hoverguard_services::graph::Graph;
use hoverguard_services::scenario::{OnTimeout, Scenario};
use hoverguard_services::sim::{row, TraceRow, TraceWriter};
use std::collections::BTreeMap;
use std::io::Write;
use std::path::Path;

/// One stream's samples, by tick, and when each tick's sample is in force.
pub(super) struct TickLog<T: Sample> {
    sub: SpoolReader<T>,
    by_tick: Vec<Option<T>>,
    /// (producer loop, lead) in the flight's schedule.
    source: (hoverguard_runtime::LoopId, u64),
    buf: Vec<T>,
    /// The latest tick received.
    newest: Option<u64>,
    /// (incarnation, publish time) of the first sample of each incarnation.
    firsts: Vec<(u32, u64)>,
    /// Samples received, a restarted producer's redone ticks included.
    received: u64,
}

impl<T: Sample> TickLog<T> {
    fn new(out: &Path, g: &Graph, sched: &Schedule, ticks: usize) -> Result<Self> {
        Ok(Self {
            sub: SpoolReader::new(out, SCHEMA_VERSION),
            by_tick: vec![None; ticks],
            source: g
                .source(sched, T::NAME)
                .ok_or_else(|| anyhow!("the flight graph publishes no `{}`", T::NAME))?,
            buf: Vec::new(),
            newest: None,
            firsts: Vec::new(),
            received: 0,
        })
    }

    /// Takes what arrived; returns it for the caller to look at. The first
    /// sample of a tick stays: a restarted producer's redo of a tick (the
    /// same values under `wait`) does not replace what consumers were sent.
    fn poll(&mut self) -> Result<&[T]> {
        self.buf.clear();
        self.sub.drain(&mut self.buf)?;
        self.received += self.buf.len() as u64;
        for v in &self.buf {
            let t = v.header().tick;
            if let Some(slot @ None) = self.by_tick.get_mut(t as usize) {
                *slot = Some(*v);
            }
            self.newest = Some(self.newest.map_or(t, |n| n.max(t)));
            let h = v.header();
            if !self.firsts.iter().any(|(i, _)| *i == h.incarnation) {
                self.firsts.push((h.incarnation, h.publish_ns));
            }
        }
        Ok(&self.buf)
    }

    /// The sample in force at tick k. Under `hold` a tick whose sample never
    /// came (its producer was down) has the last earlier one, as its
    /// consumers had, once the stream has moved past it or the flight ended.
    /// `Ok(None)`: not yet known.
    fn at(&self, sched: &Schedule, k: u64, hold: bool, ended: bool) -> Result<Option<&T>> {
        let t = tick_in_force(sched, self.source.0, self.source.1, k);
        if let Some(v) = self.by_tick.get(t as usize).and_then(Option::as_ref) {
            return Ok(Some(v));
        }
        let settled = ended || self.newest.is_some_and(|n| n > t);
        if !settled {
            return Ok(None);
        }
        if hold {
            if let Some(v) = self.by_tick[..t as usize].iter().rev().flatten().next() {
                return Ok(Some(v));
            }
        }
        if ended || !hold {
            if !ended {
                // under `wait` a later tick came first: this one is lost
                return Err(anyhow!(
                    "the monitor has no `{}` sample for tick {t}, and tick {} came; the trace would have a hole",
                    T::NAME,
                    self.newest.unwrap_or(0)
                ));
            }
            return Err(anyhow!(
                "the monitor has no `{}` sample for tick {t}; the trace would be incomplete",
                T::NAME
            ));
        }
        Ok(None)
    }
}

/// Notes a degraded mode (`bit` of `bits`) entered or left at `tick`.
fn note_bit(
    notes: &mut Vec<(&'static str, serde_json::Value)>,
    state: &mut u64,
    bit: u64,
    bits: u64,
    mode: &str,
    tick: u64,
) {
    let (was, is) = (*state & bit != 0, bits & bit != 0);
    if was != is {
        let kind = if mode.starts_with("guard") {
            "guard"
        } else {
            "degraded_mode"
        };
        notes.push((
            kind,
            serde_json::json!({"mode": mode, "state": if is { "entered" } else { "left" }, "tick": tick}),
        ));
        *state ^= bit;
    }
}

/// What the scorer takes at a tick: (true height, fault injected, alarm on).
type Score = hoverguard_services::sim::TickScore;

/// The last heartbeat of one loop.
#[derive(Clone, Copy, Debug)]
pub struct Beat {
    pub stats: LoopStats,
    /// When the loop sent it (CLOCK_MONOTONIC of the loop's process).
    pub sent_ns: u64,
    pub incarnation: u32,
}

/// The depth stream as an outside RGB-D consumer sees it: each image read
/// in place, its pairing and its pixels checked against eq. 12 at the
/// height it names, one row of `depth.csv` each.
struct DepthCheck {
    sub: Subscriber<hoverguard_schemas::DepthImage>,
    cam: hoverguard_services::vision::camera::CameraConfig,
    /// Eq. 12 at the height of the last image checked, and that height.
    scratch: Vec<f32>,
    scratch_h: Option<f64>,
    out: std::io::BufWriter<std::fs::File>,
    path: std::path::PathBuf,
}

impl DepthCheck {
    /// `adopt`: go on after what an earlier supervisor wrote. The images
    /// are not spooled (a megabyte each): those of a detach go unchecked.
    fn new(t: &Transport, s: &Scenario, path: std::path::PathBuf, adopt: bool) -> Result<Self> {
        let f = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .truncate(false)
            .open(&path)
            .and_then(|f| {
                f.set_len(if adopt { f.metadata()?.len() } else { 0 })
                    .map(|()| f)
            })
            .with_context(|| format!("cannot create {}", path.display()))?;
        let mut out = std::io::BufWriter::new(f);
        if !adopt {
            writeln!(
                out,
                "tick,capture_tick,frame,valid,height_m,pixels,eq12_equal"
            )
            .with_context(|| format!("cannot write {}", path.display()))?;
        }
        let cam = s.slam.camera.clone();
        Ok(Self {
            sub: t.subscriber(2)?,
            scratch: vec![0.0; (cam.width * cam.height) as usize],
            scratch_h: None,
            cam,
            out,
            path,
        })
    }

    fn poll(&mut self) -> Result<()> {
        let (cam, scratch, scratch_h, out) = (
            &self.cam,
            &mut self.scratch,
            &mut self.scratch_h,
            &mut self.out,
        );
        let mut err = None;
        self.sub.drain_with(|d| {
            let px = (d.width as usize * d.height as usize).min(d.depth.len());
            // bit for bit, NaN where a ray misses the ground as NaN
            let equal = if d.valid != 0 && px == scratch.len() {
                // one height from the judgement on: filled again only if it changes
                if *scratch_h != Some(d.height_m) {
                    hoverguard_services::vision::depth::fill_level_f32(cam, d.height_m, scratch);
                    *scratch_h = Some(d.height_m);
                }
                scratch
                    .iter()
                    .zip(&d.depth[..px])
                    .filter(|(a, b)| a.to_bits() == b.to_bits())
                    .count()
            } else {
                0
            };
            if let Err(e) = writeln!(
                out,
                "{},{},{},{},{},{px},{equal}",
                d.header.tick, d.capture_tick, d.frame, d.valid, d.height_m
            ) {
                err.get_or_insert(e);
            }
        })?;
        match err {
            Some(e) => Err(e).with_context(|| format!("cannot write {}", self.path.display())),
            None => Ok(()),
        }
    }
}

/// The streams the keeper spools for the monitor.
pub const SPOOLED: [&str; 8] = [
    PlantTruth::NAME,
    AltimeterSample::NAME,
    ImuSample::NAME,
    VisionPose::NAME,
    FaultStatusSample::NAME,
    VelocityReference::NAME,
    ThrustCommand::NAME,
    LoopStats::NAME,
];

/// Tick-indexed samples seen by the supervisor's monitor.
pub struct Monitor {
    schedule: Schedule,
    hold: bool,
    truth: TickLog<PlantTruth>,
    alt: TickLog<AltimeterSample>,
    pose: TickLog<VisionPose>,
    status: TickLog<FaultStatusSample>,
    vref: TickLog<VelocityReference>,
    thrust: TickLog<ThrustCommand>,
    stats: SpoolReader<LoopStats>,
    stats_received: u64,
    /// The IMU's readings: for `flight.mcap` only (not in `trace.csv`).
    imu: SpoolReader<ImuSample>,
    imu_buf: Vec<ImuSample>,
    imu_received: u64,
    /// `flight.mcap` and the events it follows, unless `--no-mcap`.
    mcap: Sink,
    /// With a depth stream in the graph: its check, `depth.csv`.
    depth: Option<DepthCheck>,
    pub(super) beats: BTreeMap<String, Beat>,
    pub(super) done_ticks: u64,
    /// Events seen in the samples (guard, degraded modes), for `events.jsonl`.
    pub(super) notes: Vec<(&'static str, serde_json::Value)>,
    command_bits: u64,
    /// The detector's alarm as last seen.
    alarm_on: bool,
    outer_bits: u64,
    inner_bits: u64,
    pub(super) episodes: EpisodeTracker,
    pub(super) mode: u8,
    /// Rows written so far, kept for the scorer and the plots.
    pub(super) rows: Vec<TraceRow>,
    scores: Vec<Score>,
    trace: Option<TraceWriter<std::fs::File>>,
    /// Rows an earlier supervisor wrote: rebuilt, not written again.
    pub(super) written: u64,
    /// Notes an earlier supervisor logged, as their canonical lines.
    logged: Vec<String>,
    tick_s: f64,
    last_tick: u64,
}

impl Monitor {
    /// The monitor of the flight in `out`. `adopt`: the events of a flight
    /// an earlier supervisor left; its `trace.csv` and notes go on after
    /// what it wrote.
    pub fn new(
        t: &Transport,
        g: &Graph,
        s: &Scenario,
        out: &Path,
        adopt: Option<&[serde_json::Value]>,
        mcap: Option<FlightMcap>,
    ) -> Result<Self> {
        let sched = g.schedule(s);
        let ticks = s.last_tick() as usize + 1;
        let trace = out.join("trace.csv");
        let (w, written) = match adopt {
            None => (new_trace(&trace)?, 0),
            Some(_) => resume_trace(&trace)?,
        };
        let logged = adopt.map(logged_notes).unwrap_or_default();
        Ok(Self {
            truth: TickLog::new(out, g, &sched, ticks)?,
            alt: TickLog::new(out, g, &sched, ticks)?,
            pose: TickLog::new(out, g, &sched, ticks)?,
            status: TickLog::new(out, g, &sched, ticks)?,
            vref: TickLog::new(out, g, &sched, ticks)?,
            thrust: TickLog::new(out, g, &sched, ticks)?,
            stats: SpoolReader::new(out, SCHEMA_VERSION),
            stats_received: 0,
            imu: SpoolReader::new(out, SCHEMA_VERSION),
            imu_buf: Vec::new(),
            imu_received: 0,
            mcap: Sink::new(mcap, &out.join("events.jsonl")),
            depth: match g.producer(hoverguard_schemas::DepthImage::NAME) {
                Some(_) => Some(DepthCheck::new(
                    t,
                    s,
                    out.join("depth.csv"),
                    adopt.is_some(),
                )?),
                None => None,
            },
            schedule: sched,
            hold: s.timing.on_timeout == OnTimeout::Hold,
            beats: BTreeMap::new(),
            done_ticks: 0,
            notes: Vec::new(),
            command_bits: 0,
            alarm_on: false,
            outer_bits: 0,
            inner_bits: 0,
            episodes: EpisodeTracker::default(),
            mode: 0,
            rows: Vec::new(),
            scores: Vec::new(),
            trace: Some(w),
            written,
            logged,
            tick_s: s.tick_s(),
            last_tick: s.last_tick(),
        })
    }

    /// Takes what arrived and appends the rows it completed to `trace.csv`.
    pub fn poll(&mut self) -> Result<()> {
        let m = &mut self.mcap;
        m.samples(self.truth.poll()?);
        m.samples(self.alt.poll()?);
        self.imu_buf.clear();
        self.imu.drain(&mut self.imu_buf)?;
        self.imu_received += self.imu_buf.len() as u64;
        m.samples(&self.imu_buf);
        m.samples(self.pose.poll()?);
        m.samples(self.status.poll()?);
        m.samples(self.vref.poll()?);
        m.samples(self.thrust.poll()?);
        for x in &self.truth.buf {
            // truth(k+1) says what the actuators applied at step k
            let tick = x.header.tick.saturating_sub(1);
            for (bit, mode) in [
                (1, "guard: command out of range, hover applied"),
                (2, "controller down: hover thrust"),
            ] {
                note_bit(
                    &mut self.notes,
                    &mut self.command_bits,
                    bit,
                    (x.command == bit) as u64 * bit,
                    mode,
                    tick,
                );
            }
        }
        if let Some(d) = &mut self.depth {
            d.poll()?;
        }
        for s in &self.status.buf {
            self.episodes.update(s.header.tick, s.fault != 0);
            if (s.fault != 0) != self.alarm_on {
                // the detector's verdict: a sensor fault found, or gone
                self.alarm_on = s.fault != 0;
                self.notes.push((
                    "alarm",
                    serde_json::json!({
                        "state": if self.alarm_on { "raised" } else { "cleared" },
                        "tick": s.header.tick,
                        "j_eval": s.j_eval,
                    }),
                ));
            }
        }
        for v in &self.vref.buf {
            self.mode = v.mode;
            for (bit, mode) in [
                (1, "detector down: outer law falls back to PD"),
                (2, "vision down: outer command held"),
                (4, "vision down: altitude held on the altimeter (alarm)"),
            ] {
                note_bit(
                    &mut self.notes,
                    &mut self.outer_bits,
                    bit,
                    v.degraded as u64,
                    mode,
                    v.header.tick,
                );
            }
        }
        for t in &self.thrust.buf {
            self.done_ticks = self.done_ticks.max(t.header.tick + 1);
            note_bit(
                &mut self.notes,
                &mut self.inner_bits,
                1,
                t.degraded,
                "sensors down: inner loop holds its thrust",
                t.header.tick,
            );
        }
        let mut ls = Vec::new();
        self.stats.drain(&mut ls)?;
        self.stats_received += ls.len() as u64;
        self.mcap.samples(&ls);
        self.mcap.events_and_flush();
        self.drop_logged_notes();
        for l in ls {
            self.beats.insert(
                l.name_str().to_string(),
                Beat {
                    stats: l,
                    sent_ns: l.header.publish_ns,
                    incarnation: l.header.incarnation,
                },
            );
        }
        self.write_rows(false)
    }

    /// Row k and what the scorer takes at k: (true height, fault injected, alarm on).
    fn row_at(&self, k: u64, ended: bool) -> Result<Option<(TraceRow, Score)>> {
        let (sc, h) = (&self.schedule, self.hold);
        let (Some(x), Some(a), Some(p), Some(st), Some(v), Some(u)) = (
            self.truth.at(sc, k, h, ended)?,
            self.alt.at(sc, k, h, ended)?,
            self.pose.at(sc, k, h, ended)?,
            self.status.at(sc, k, h, ended)?,
            self.vref.at(sc, k, h, ended)?,
            self.thrust.at(sc, k, h, ended)?,
        ) else {
            return Ok(None);
        };
        Ok(Some((
            row(k, self.tick_s, (x, a, p, st, v, u)),
            Score::of(x, a, st),
        )))
    }

    /// Writes every row that is complete; `ended`: the flight is over, and
    /// every row must be.
    fn write_rows(&mut self, ended: bool) -> Result<()> {
        let mut n = 0;
        while (self.rows.len() as u64) <= self.last_tick {
            let k = self.rows.len() as u64;
            match self.row_at(k, ended)? {
                Some((r, score)) => {
                    match &mut self.trace {
                        Some(w) if k >= self.written => {
                            w.row(&r).context("cannot write trace.csv")?
                        }
                        _ => {}
                    }
                    self.rows.push(r);
                    self.scores.push(score);
                    n += 1;
                }
                None => break,
            }
        }
        if n > 0 {
            if let Some(w) = &mut self.trace {
                w.flush().context("cannot write trace.csv")?;
            }
        }
        Ok(())
    }

    /// The flight is over: the rest of the trace, complete or an error that
    /// names its first hole.
    pub fn finish(&mut self) -> Result<&[TraceRow]> {
        self.write_rows(true)?;
        if let Some(w) = self.trace.take() {
            // a result file: synced when the flight is over
            w.into_inner()
                .and_then(|f| Ok(f.sync_all()?))
                .context("cannot write trace.csv")?;
        }
        if let Some(mut d) = self.depth.take() {
            d.poll()?;
            d.out
                .flush()
                .with_context(|| format!("cannot write {}", d.path.display()))?;
        }
        Ok(&self.rows)
    }

    /// Samples received of each spooled stream: what `flight.mcap` holds.
    pub fn received(&self) -> BTreeMap<&'static str, u64> {
        BTreeMap::from([
            (PlantTruth::NAME, self.truth.received),
            (AltimeterSample::NAME, self.alt.received),
            (ImuSample::NAME, self.imu_received),
            (VisionPose::NAME, self.pose.received),
            (FaultStatusSample::NAME, self.status.received),
            (VelocityReference::NAME, self.vref.received),
            (ThrustCommand::NAME, self.thrust.received),
            (LoopStats::NAME, self.stats_received),
        ])
    }

    /// Ends `flight.mcap`, if written: the rest of the events, `files`
    /// attached (named under `out`), the indexes and the summary. Its size
    /// in bytes; `None` under `--no-mcap` or once a write failed.
    pub fn close_mcap(&mut self, out: &Path, files: &[std::path::PathBuf]) -> Option<u64> {
        self.mcap.close(out, files)
    }

    /// Why `flight.mcap` ended before the flight, if it did.
    pub fn mcap_failed(&self) -> Option<&str> {
        self.mcap.failed()
    }

    /// When the first sample of incarnation `inc` was published on any of
    /// `streams` (of those the monitor logs).
    pub fn first_sample(&self, streams: &[&str], inc: u32) -> Option<u64> {
        let of = |name: &str, f: &[(u32, u64)]| {
            streams
                .contains(&name)
                .then(|| f.iter().find(|(i, _)| *i == inc).map(|x| x.1))
                .flatten()
        };
        [
            of(hoverguard_schemas::PlantTruth::NAME, &self.truth.firsts),
            of(AltimeterSample::NAME, &self.alt.firsts),
            of(hoverguard_schemas::VisionPose::NAME, &self.pose.firsts),
            of(FaultStatusSample::NAME, &self.status.firsts),
            of(VelocityReference::NAME, &self.vref.firsts),
            of(ThrustCommand::NAME, &self.thrust.firsts),
        ]
        .into_iter()
        .flatten()
        .min()
    }

    /// Notes an earlier supervisor already logged are not logged twice.
    fn drop_logged_notes(&mut self) {
        if self.logged.is_empty() {
            return;
        }
        let logged = &mut self.logged;
        self.notes.retain(|(kind, v)| {
            let line = note_line(kind, v);
            match logged.iter().position(|l| *l == line) {
                Some(i) => {
                    logged.remove(i);
                    false
                }
                None => true,
            }
        });
    }

    pub fn misses(&self) -> u64 {
        self.beats.values().map(|b| b.stats.deadline_misses).sum()
    }

    /// What the scorer takes at tick k: (true height, fault injected, alarm on).
    pub fn score_inputs(&self, k: u64) -> Option<Score> {
        self.scores.get(k as usize).copied()
    }
}

/// The kinds of event the monitor notes from the samples.
const NOTE_KINDS: [&str; 3] = ["alarm", "degraded_mode", "guard"];

/// A note as one canonical line: its kind and fields, without its times.
fn note_line(kind: &str, v: &serde_json::Value) -> String {
    let mut m = v.as_object().cloned().unwrap_or_default();
    m.insert("event".into(), kind.into());
    serde_json::Value::Object(m).to_string()
}

/// The notes among `events`, as [`note_line`]s.
fn logged_notes(events: &[serde_json::Value]) -> Vec<String> {
    let mut v = Vec::new();
    for e in events {
        let Some(mut m) = e.as_object().cloned() else {
            continue;
        };
        let kind = m.get("event").and_then(|k| k.as_str()).unwrap_or("");
        if NOTE_KINDS.contains(&kind) {
            m.remove("t_ns");
            m.remove("flight_s");
            v.push(serde_json::Value::Object(m).to_string());
        }
    }
    v
}

fn new_trace(path: &Path) -> Result<TraceWriter<std::fs::File>> {
    let f =
        std::fs::File::create(path).with_context(|| format!("cannot create {}", path.display()))?;
    TraceWriter::new(f).with_context(|| format!("cannot write {}", path.display()))
}

/// `trace.csv` as an earlier supervisor left it, cut after its last whole
/// line, open for its next row; and how many rows it holds.
fn resume_trace(path: &Path) -> Result<(TraceWriter<std::fs::File>, u64)> {
    let text = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    let whole = text.iter().rposition(|&b| b == b'\n').map_or(0, |i| i + 1);
    let lines = text[..whole].iter().filter(|&&b| b == b'\n').count() as u64;
    let f = std::fs::OpenOptions::new()
        .write(true)
        .open(path)
        .with_context(|| format!("cannot open {}", path.display()))?;
    f.set_len(whole as u64)
        .with_context(|| format!("cannot cut {}", path.display()))?;
    if lines == 0 {
        return Ok((new_trace(path)?, 0));
    }
    let mut f = f;
    use std::io::Seek;
    f.seek(std::io::SeekFrom::End(0))
        .with_context(|| format!("cannot open {}", path.display()))?;
    // the header is the first line
    Ok((TraceWriter::resume(f), lines - 1))
}
