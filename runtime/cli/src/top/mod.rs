//! `runtime top [RUN]`: a live terminal view of a running flight. It reads
//! the flight as any client does (its own iceoryx2 subscribers, the
//! keeper's registry, `events.jsonl`) and publishes nothing, so the flight
//! does not know it is watched.

pub mod state;
pub mod view;

use crate::args::Usage;
use anyhow::{Context, Result};
use hoverguard_runtime::clock::monotonic_ns;
use hoverguard_runtime::events::FlightClock;
use hoverguard_runtime::keeper::{read_registry, registry_path};
use hoverguard_runtime::space::RunSpace;
use hoverguard_runtime::transport::{Subscriber, Transport};
use hoverguard_schemas::{
    AltimeterSample, FaultStatusSample, LoopStats, PlantTruth, Sample, ThrustCommand,
    VelocityReference, VisionPose, SCHEMA_VERSION,
};
use hoverguard_services::flight::graph_of;
use hoverguard_services::ftc_control::Mode;
use hoverguard_services::scenario::Scenario;
use ratatui::crossterm::event::{self, Event, KeyCode, KeyEventKind, KeyModifiers};
use serde_json::Value;
use state::{LoopRow, TopState};
use std::io::{BufRead, Seek};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

#[derive(clap::Args)]
pub struct TopArgs {
    /// The flight (`runtime ps`); may be left out when only one flies.
    run: Option<String>,
    /// Redraw every this many milliseconds.
    #[arg(long, default_value_t = 200, value_parser = clap::value_parser!(u64).range(20..=10_000))]
    refresh_ms: u64,
}

pub fn run(a: &TopArgs) -> Result<ExitCode> {
    let f = pick(a.run.as_deref())?;
    if !std::io::IsTerminal::is_terminal(&std::io::stdout()) {
        return Err(Usage(
            "runtime top draws on a terminal; stdout is not one (see `runtime ps --json`)".into(),
        )
        .into());
    }
    let mut src = Source::open(&f)?;
    hoverguard_runtime::signals::install();
    let mut term = ratatui::init();
    let r = watch(&mut term, &mut src, Duration::from_millis(a.refresh_ms));
    ratatui::restore();
    r.map(|()| ExitCode::SUCCESS)
}

fn watch(term: &mut ratatui::DefaultTerminal, src: &mut Source, every: Duration) -> Result<()> {
    let mut over_frames = 0;
    loop {
        src.update();
        term.draw(|fr| view::draw(fr, &src.state))?;
        if src.state.over {
            // the last frame stays a moment, then top ends with the flight
            over_frames += 1;
            if over_frames > 5 {
                return Ok(());
            }
        }
        if hoverguard_runtime::signals::stop_requested() || quit_pressed(every)? {
            return Ok(());
        }
    }
}

/// Waits up to `every` for a key; q, Esc or Ctrl-C quits.
fn quit_pressed(every: Duration) -> Result<bool> {
    if !event::poll(every)? {
        return Ok(false);
    }
    Ok(match event::read()? {
        Event::Key(k) if k.kind == KeyEventKind::Press => {
            matches!(k.code, KeyCode::Char('q') | KeyCode::Esc)
                || (k.code == KeyCode::Char('c') && k.modifiers.contains(KeyModifiers::CONTROL))
        }
        _ => false,
    })
}

/// The registry of flight `run`, or of the only one flying.
fn pick(run: Option<&str>) -> Result<Value> {
    let all = crate::launch::flights();
    let names = || {
        let v: Vec<&str> = all.iter().filter_map(|f| f["run"].as_str()).collect();
        if v.is_empty() {
            "none".to_string()
        } else {
            v.join(", ")
        }
    };
    match run {
        Some(r) => read_registry(&registry_path(r)).ok_or_else(|| {
            Usage(format!(
                "RUN {r}: no such flight of this user is running (running: {})",
                names()
            ))
            .into()
        }),
        None if all.len() == 1 => Ok(all[0].clone()),
        None => Err(Usage(format!(
            "give RUN: {} flights are running ({})",
            all.len(),
            names()
        ))
        .into()),
    }
}

/// A stream whose age is shown.
struct Aged<T: Sample> {
    sub: Subscriber<T>,
    buf: Vec<T>,
    last_ns: Option<u64>,
}

impl<T: Sample> Aged<T> {
    fn new(t: &Transport) -> Result<Self> {
        Ok(Self {
            sub: t.subscriber(256)?,
            buf: Vec::new(),
            last_ns: None,
        })
    }

    /// What arrived; a sample the transport refuses is skipped, not fatal.
    fn poll(&mut self) -> &[T] {
        self.buf.clear();
        let _ = self.sub.drain(&mut self.buf);
        if let Some(s) = self.buf.last() {
            self.last_ns = Some(s.header().publish_ns);
        }
        &self.buf
    }
}

struct Source {
    state: TopState,
    clock: FlightClock,
    tick_s: f64,
    registry: PathBuf,
    events: PathBuf,
    events_at: u64,
    /// Each loop's last heartbeat (publish time).
    beats: std::collections::BTreeMap<String, u64>,
    stats: Aged<LoopStats>,
    truth: Aged<PlantTruth>,
    vref: Aged<VelocityReference>,
    status: Aged<FaultStatusSample>,
    alt: Aged<AltimeterSample>,
    pose: Aged<VisionPose>,
    thrust: Aged<ThrustCommand>,
    // dropped last: the subscribers above are its ports
    _transport: Transport,
    _space: RunSpace,
}

impl Source {
    fn open(f: &Value) -> Result<Self> {
        let run = f["run"].as_str().context("registry: no run")?.to_string();
        let out = PathBuf::from(f["out"].as_str().context("registry: no out")?);
        let file = out.join("scenario.toml");
        let s = Scenario::load(&file.display().to_string())
            .with_context(|| format!("the flight's scenario {}", file.display()))?;
        let space = RunSpace::open(&run)?;
        let name = format!("hoverguard.top.{}", std::process::id());
        let t = Transport::new(&name, &space, SCHEMA_VERSION)?;
        let g = graph_of(&s);
        let sched = g.schedule(&s);
        // a node's loop beats; a sub-rate stream's release has no loop of its own
        let loops = sched
            .loops()
            .iter()
            .filter_map(|l| {
                let n = g.nodes.iter().find(|n| n.name == l.name)?;
                Some(LoopRow {
                    name: l.name.clone(),
                    service: n.service.to_string(),
                    period_ms: l.period_ns as f64 / 1e6,
                    ..Default::default()
                })
            })
            .collect();
        let str_of = |k: &str| f[k].as_str().unwrap_or("?").to_string();
        let state = TopState {
            run: run.clone(),
            scenario: str_of("scenario"),
            law: str_of("controller"),
            duration_s: s.duration_s,
            z_ref: s.outer.z_ref,
            mode: "unknown".into(),
            loops,
            ..Default::default()
        };
        Ok(Self {
            state,
            clock: FlightClock {
                epoch_ns: f["epoch_ns"].as_u64().unwrap_or(0),
                scale: f["time_scale"].as_u64().unwrap_or(1),
            },
            tick_s: s.tick_s(),
            registry: registry_path(&run),
            events: out.join("events.jsonl"),
            events_at: 0,
            beats: Default::default(),
            stats: Aged::new(&t)?,
            truth: Aged::new(&t)?,
            vref: Aged::new(&t)?,
            status: Aged::new(&t)?,
            alt: Aged::new(&t)?,
            pose: Aged::new(&t)?,
            thrust: Aged::new(&t)?,
            _transport: t,
            _space: space,
        })
    }

    fn update(&mut self) {
        let now = monotonic_ns();
        let st = &mut self.state;
        match read_registry(&self.registry) {
            Some(f) => st.attached = f["attached"] == true,
            None => st.over = true,
        }
        st.flight_s = self.clock.flight_s(now).clamp(0.0, st.duration_s);
        for l in self.stats.poll() {
            if let Some(row) = st.loops.iter_mut().find(|r| r.name == l.name_str()) {
                row.jobs = l.jobs;
                row.misses = l.deadline_misses;
                row.lateness_p50_ns = l.lateness_p50_ns;
                row.lateness_p99_ns = l.lateness_p99_ns;
                row.exec_p99_ns = l.exec_p99_ns;
                row.last_tick = l.last_tick;
                row.waiting = l.waiting != 0;
                self.beats.insert(row.name.clone(), l.header.publish_ns);
            }
        }
        for row in st.loops.iter_mut() {
            if let Some(p) = self.beats.get(&row.name) {
                row.beat_age_ms = Some(now.saturating_sub(*p) as f64 / 1e6);
            }
        }
        for x in self.truth.poll() {
            st.push_z(x.header.tick as f64 * self.tick_s, x.z);
        }
        if let Some(v) = self.vref.poll().last() {
            st.mode = Mode::try_from(v.mode)
                .map_or("unknown", Mode::label)
                .to_string();
        }
        if let Some(s) = self.status.poll().last() {
            st.alarm = s.fault != 0;
            st.j_eval = s.j_eval;
        }
        self.alt.poll();
        self.pose.poll();
        self.thrust.poll();
        let age = |l: Option<u64>| l.map(|p| now.saturating_sub(p) as f64 / 1e6);
        st.streams = vec![
            ("truth".into(), age(self.truth.last_ns)),
            ("altimeter".into(), age(self.alt.last_ns)),
            ("pose".into(), age(self.pose.last_ns)),
            ("fault_status".into(), age(self.status.last_ns)),
            ("v_ref".into(), age(self.vref.last_ns)),
            ("thrust".into(), age(self.thrust.last_ns)),
        ];
        self.read_events();
    }

    /// The lines `events.jsonl` gained since the last read (whole ones).
    fn read_events(&mut self) {
        let Ok(mut f) = std::fs::File::open(&self.events) else {
            return;
        };
        if f.seek(std::io::SeekFrom::Start(self.events_at)).is_err() {
            return;
        }
        let mut r = std::io::BufReader::new(f);
        let mut line = String::new();
        while r.read_line(&mut line).is_ok_and(|n| n > 0) {
            if !line.ends_with('\n') {
                break;
            }
            self.events_at += line.len() as u64;
            self.state.push_event(line.trim_end());
            line.clear();
        }
    }
}
