//! The loan → step → send cycle of one node on its periodic thread, and the
//! host that runs every node of a service, one thread each.

use super::error::ProcessError;
use super::host::{Host, Progress};
use super::ports::PortMaker;
use crate::graph::{Graph, NodeDecl};
use crate::node::{Node, Ports, RunArgs};
use hoverguard_runtime::clock::monotonic_ns;
use hoverguard_runtime::hist::LatencyHist;
use hoverguard_runtime::record::{Entry, Restart};
use hoverguard_runtime::transport::{Publisher, TransportError};
use hoverguard_runtime::{signals, LoopId, Releases, TickCtx};
use hoverguard_schemas::{
    bulk_state_stream, state_stream, BulkSnapshot, NodeSnapshot, MAX_BULK_STATE_BYTES,
    MAX_STATE_BYTES,
};

/// Runs every node of the host's service, each on its own thread; the
/// first real failure is reported, and a stop it caused in the others is not.
pub(super) fn host(h: &Host, graph: &Graph) -> Result<(), ProcessError> {
    let nodes: Vec<&NodeDecl> = graph
        .nodes
        .iter()
        .filter(|n| n.service == h.service)
        .collect();
    let results: Vec<Result<(), ProcessError>> = std::thread::scope(|scope| {
        let threads: Vec<_> = nodes
            .iter()
            .map(|n| {
                std::thread::Builder::new()
                    .name(n.name.into())
                    // a port's send may move a whole sample (a transport
                    // fault's delayed copy): room for a few of a frame
                    .stack_size(
                        hoverguard_runtime::rt::THREAD_STACK_BYTES + 4 * n.kind.largest_output(),
                    )
                    .spawn_scoped(scope, move || {
                        let r = n.kind.run_process(h, n);
                        if r.is_err() {
                            signals::request_stop();
                        }
                        r
                    })
            })
            .collect();
        threads
            .into_iter()
            .zip(&nodes)
            .map(|(t, n)| match t {
                Ok(t) => t
                    .join()
                    .unwrap_or_else(|_| Err(ProcessError::Panicked(n.name.to_string()))),
                Err(e) => {
                    signals::request_stop();
                    Err(ProcessError::Spawn {
                        thread: n.name.to_string(),
                        source: e,
                    })
                }
            })
            .collect()
    });
    let mut first_stop = None;
    for r in results {
        match r {
            Err(e) if !e.is_stop() => return Err(e),
            Err(e) => first_stop = first_stop.or(Some(e)),
            Ok(()) => {}
        }
    }
    first_stop.map_or(Ok(()), Err)
}

/// Publishes a node's snapshot after each release: the launcher keeps the
/// last few, and a restart hands one back. A node with bulk state (the
/// tracker's map and frames) publishes `BulkSnapshot`s on a `bulk/` stream.
enum StatePort {
    Fixed(Publisher<NodeSnapshot>),
    Bulk(Publisher<BulkSnapshot>),
}

impl StatePort {
    fn open<N: Node>(
        t: &hoverguard_runtime::transport::Transport,
        node: &str,
    ) -> Result<Self, TransportError> {
        const { assert!(size_of::<N::State>() <= MAX_STATE_BYTES) };
        const { assert!(size_of::<N::State>() + N::BULK_STATE_BYTES <= MAX_BULK_STATE_BYTES) };
        Ok(if N::BULK_STATE_BYTES > 0 {
            let stream: &'static str = Box::leak(bulk_state_stream(node).into_boxed_str());
            StatePort::Bulk(t.publisher_at::<BulkSnapshot>(stream)?)
        } else {
            let stream: &'static str = Box::leak(state_stream(node).into_boxed_str());
            StatePort::Fixed(t.publisher_at::<NodeSnapshot>(stream)?)
        })
    }

    fn update_connections(&self) {
        match self {
            StatePort::Fixed(p) => p.update_connections(),
            StatePort::Bulk(p) => p.update_connections(),
        }
    }

    fn publish<N: Node>(&mut self, node: &N, resume_tick: u64) -> Result<(), TransportError> {
        let st = node.snapshot();
        let fixed = bytemuck::bytes_of(&st);
        match self {
            StatePort::Fixed(p) => {
                let mut loan = p.loan()?;
                loan.resume_tick = resume_tick;
                loan.len = fixed.len() as u32;
                loan.state[..fixed.len()].copy_from_slice(fixed);
                p.send(resume_tick, loan).map(|_| ())
            }
            StatePort::Bulk(p) => {
                // written in place: a megabyte is never built on the stack
                let mut loan = p.loan_in_place()?;
                loan.resume_tick = resume_tick;
                loan.state[..fixed.len()].copy_from_slice(fixed);
                let end = fixed.len() + N::BULK_STATE_BYTES;
                let used = node.snapshot_bulk(&mut loan.state[fixed.len()..end]);
                loan.len = (fixed.len() + used) as u32;
                p.send(resume_tick, loan).map(|_| ())
            }
        }
    }
}

/// The node built from the host's scenario, and restored from its
/// snapshot on a restart: with the first release it has not run.
fn new_node<N: Node>(h: &Host, decl: &NodeDecl) -> Result<(N, u64), ProcessError> {
    let args = RunArgs {
        law: h.law,
        seed: h.seed,
        rng: h.rng,
        schedule: h.schedule.clone(),
        // one plant a process: there is no batch to step as lanes
        lanes: hoverguard_runtime::lanes::Lanes::Scalar,
    };
    let mut node = N::new(&h.scenario, &args)?;
    if h.incarnation > 0 {
        let ms = h.since_start_ms();
        eprintln!(
            "{}.{}: ports open {ms:.1} ms after the process started",
            h.service, decl.name
        );
    }
    let mut resume = 0;
    if let Some(r) = h.restore_of(decl.name) {
        crate::node::restore_bytes(&mut node, &r.state).map_err(|source| {
            ProcessError::Snapshot {
                node: decl.name,
                source,
            }
        })?;
        resume = r.resume_tick;
    }
    Ok((node, resume))
}

/// A process fault of the test harness, acted out here (`runtime inject`),
/// and told to the flight's record.
fn act_injected(h: &Host, name: &str, k: u64) -> Result<(), ProcessError> {
    let fault = signals::injected();
    if let (Some(f), Some(rec)) = (&fault, &h.record) {
        rec.put(&Entry::Fault {
            node: name.to_string(),
            kind: match f {
                signals::Injected::Exit(_) => "exit",
                signals::Injected::Hang => "hang",
            }
            .to_string(),
            tick: k,
        });
    }
    match fault {
        Some(signals::Injected::Exit(code)) => {
            eprintln!("{name}: injected fault: exit {code} at tick {k}");
            std::process::exit(code);
        }
        Some(signals::Injected::Hang) => {
            eprintln!("{name}: injected fault: hang at tick {k}");
            while !signals::stop_requested() {
                std::thread::sleep(std::time::Duration::from_millis(10));
            }
            Err(ProcessError::HungStopped)
        }
        None => Ok(()),
    }
}

/// Tells the flight's record that a node restored from its snapshot of
/// resume tick `resume` began at release `first`.
fn record_restart(h: &Host, (node, resume, state): (&str, u64, Vec<u8>), first: u64) {
    if let Some(rec) = &h.record {
        rec.put(&Entry::Restart(Restart {
            node: node.to_string(),
            resume,
            first,
            state,
        }));
    }
}

/// A `job_delay` fault on this node's service: its windows in ticks, and
/// the loop's period that its shares are of.
struct JobDelay {
    windows: Vec<(u64, u64, f64)>,
    period_ns: u64,
    seed: u64,
    node: &'static str,
    time_scale: u64,
}

impl JobDelay {
    fn of(h: &Host, decl: &NodeDecl) -> Self {
        use crate::faults::{FaultSpec, ProcessFault, Target};
        let s = &h.scenario;
        let tick = |t: f64| (t * 1e9 / s.tick_ns as f64).round() as u64;
        let windows = s
            .faults
            .iter()
            .filter(|f| f.target == Target::Service(h.service.to_string()))
            .filter_map(|f| match f.spec {
                FaultSpec::Process(ProcessFault::JobDelay {
                    start,
                    end,
                    max_share,
                }) => Some((tick(start), tick(end), max_share)),
                _ => None,
            })
            .collect();
        Self {
            windows,
            period_ns: decl.period.ns(s),
            seed: h.seed,
            node: decl.name,
            time_scale: h.time_scale.max(1),
        }
    }

    /// Waits job `k`'s seeded time, if a window holds it.
    fn wait(&self, k: u64) {
        let Some(&(_, _, share)) = self.windows.iter().find(|w| (w.0..=w.1).contains(&k)) else {
            return;
        };
        let ns = crate::faults::job_delay_ns(self.seed, self.node, k, share, self.period_ns);
        std::thread::sleep(std::time::Duration::from_nanos(ns / self.time_scale));
    }
}

/// What a job's end under LET says of its outputs.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
enum Late {
    /// Within its LET (or under `wait`): sent.
    Send,
    /// Past it, under `hold`: not sent; its consumers hold, as for a lost sample.
    Drop,
    /// As `Drop`, and the node's next release is skipped (`on_overrun = "skip"`).
    Skip,
}

/// Under LET, whether the job of release `k` ended past its LET's end (the
/// instant of tick k + LET at its phase), by the producer's own clock: the
/// record says so with how late, and the node's `on_overrun` decides.
fn let_overrun(
    h: &Host,
    (decl, own): (&NodeDecl, LoopId),
    r: &hoverguard_runtime::periodic::Release,
    k: u64,
) -> Result<Late, ProcessError> {
    use crate::scenario::Overrun;
    if !decl.under_let {
        return Ok(Late::Send);
    }
    let now = monotonic_ns();
    let end = h.let_end_ns(own, decl.lead_ticks, k + decl.lead_ticks);
    if now <= end {
        return Ok(Late::Send);
    }
    let by_ns = now - end;
    if let Some(rec) = &h.record {
        rec.put(&Entry::LetOverrun {
            node: decl.name.to_string(),
            tick: k,
            by_ns,
        });
    }
    let hold = matches!(h.policy(r), hoverguard_runtime::transport::LatePolicy::Hold);
    Ok(match decl.on_overrun {
        Overrun::Stop => {
            return Err(ProcessError::LetStop {
                node: decl.name,
                tick: k,
                by_ns,
            })
        }
        _ if !hold => Late::Send,
        Overrun::Hold => Late::Drop,
        Overrun::Skip => Late::Skip,
    })
}

/// Which loops are due at release `k`; releases a loop passed over are not.
fn mark_due(due: &mut [bool], cursors: &mut [Releases], k: u64) {
    for (d, c) in due.iter_mut().zip(cursors.iter_mut()) {
        while c.next_tick() < k {
            c.take(c.next_tick());
        }
        *d = c.next_tick() == k && c.take(k);
    }
}

/// A node's outputs on their way. A leading node's outputs of release k
/// are the samples of tick k + lead: sent at its next release if that is
/// the tick (the plant), else when made (the tracker; every node under LET,
/// unless past its LET's end under `hold`); its first from `initial`, of
/// its state (under LET only at a fresh start: a restarted node's dead self
/// sent its last).
struct Sends<N: Node> {
    pending: Option<(u64, <N::Out as Ports>::Loans)>,
    first: bool,
    /// The release an overrun's `skip` passes over.
    skip: Option<u64>,
    /// The vehicle's end to end: when each of its last outputs was sent,
    /// (tick, ns) by tick mod 64, and the ticks from its output to the
    /// input that answers it ([`Graph::answer_ticks`]).
    sent: Vec<(u64, u64)>,
    answer_ticks: u64,
    /// truth(k) sent → thrust(k + answer_ticks) received, the vehicle's.
    round_trip: Option<LatencyHist>,
}

impl<N: Node> Sends<N> {
    fn new(h: &Host, decl: &NodeDecl, fresh_start: bool) -> Self {
        let facts = h.loops.iter().find(|l| l.name == decl.name);
        let answer = facts.and_then(|l| l.answer_ticks);
        let answer = answer.filter(|_| decl.lead_ticks > 0);
        Self {
            pending: None,
            first: decl.lead_ticks > 0 && (!decl.under_let || fresh_start),
            skip: None,
            sent: vec![(u64::MAX, 0); if answer.is_some() { 64 } else { 0 }],
            answer_ticks: answer.unwrap_or(0),
            round_trip: answer.map(|_| LatencyHist::new()),
        }
    }

    /// At release `k`, before the inputs: the first outputs from `initial`,
    /// and the kept ones sent (the node resumes at `k`: it has not stepped it).
    fn begin(
        &mut self,
        node: &mut N,
        outs: &mut <N::Out as Ports>::OutPorts,
        state: &mut StatePort,
        k: u64,
    ) -> Result<(), ProcessError> {
        if std::mem::take(&mut self.first) {
            let mut l = N::Out::loan(outs)?;
            node.initial(N::Out::loan_muts(&mut l));
            self.pending = Some((k, l));
        }
        if let Some((tick, l)) = self.pending.take() {
            let ns = N::Out::send(outs, l, tick)?;
            self.note_sent(tick, ns);
            state.publish(node, k)?;
        }
        Ok(())
    }

    fn note_sent(&mut self, tick: u64, ns: u64) {
        if let Some(slot) = self.sent.get_mut((tick % 64) as usize) {
            *slot = (tick, ns);
        }
    }

    /// Release `k`'s inputs are in: the vehicle's answer to its output of
    /// tick k − answer_ticks, timed.
    fn answered(&mut self, k: u64) {
        let Some(rt) = self.round_trip.as_mut() else {
            return;
        };
        let Some(of) = k.checked_sub(self.answer_ticks) else {
            return;
        };
        let (tick, ns) = self.sent[(of % 64) as usize];
        if tick == of {
            rt.record(monotonic_ns().saturating_sub(ns));
        }
    }

    /// Whether release `k` is the one an overrun's `skip` passes over: it
    /// is recorded, and the node's state resumes at its next release.
    fn skipped(&mut self, h: &Host, decl: &NodeDecl, k: u64) -> bool {
        let Some(s) = self.skip.take_if(|s| *s <= k) else {
            return false;
        };
        if s < k {
            // the loop passed over it already
            return false;
        }
        if let Some(rec) = &h.record {
            rec.put(&Entry::Skipped {
                node: decl.name.to_string(),
                release: k,
            });
        }
        true
    }

    /// Release `r`'s outputs, made: sent for their tick, or kept for the
    /// next release (`next`) when that is their tick (then true: its state
    /// is published once they are sent), or, past their LET's end, as the
    /// node's `on_overrun` says.
    fn made(
        &mut self,
        (h, decl, own): (&Host, &NodeDecl, LoopId),
        r: &hoverguard_runtime::periodic::Release,
        next: u64,
        (outs, loans): (&mut <N::Out as Ports>::OutPorts, <N::Out as Ports>::Loans),
    ) -> Result<bool, ProcessError> {
        let at = r.tick + decl.lead_ticks;
        if decl.lead_ticks > 0 && at == next && !decl.under_let {
            self.pending = Some((at, loans));
            return Ok(true);
        }
        let late = if decl.lead_ticks == 0 {
            Late::Send
        } else {
            let_overrun(h, (decl, own), r, r.tick)?
        };
        if late == Late::Send {
            let ns = N::Out::send(outs, loans, at)?;
            self.note_sent(at, ns);
        }
        self.skip = (late == Late::Skip).then_some(next);
        Ok(false)
    }
}

/// Runs node `N` as declared by `decl` on the calling thread: real-time
/// settings, ports, then every release until the last tick or a stop.
pub fn run_node<N: Node>(h: &Host, decl: &NodeDecl) -> Result<(), ProcessError> {
    // set up at normal priority: a set-up step of iceoryx2 that waits on
    // another process must never spin above it on a shared CPU
    let t = h.transport(decl.name)?;
    let maker = PortMaker {
        host: h,
        transport: &t,
        node: decl.name,
    };
    let mut ins = N::In::open_in(&maker)?;
    let mut outs = N::Out::open_out(&maker)?;
    let mut state = StatePort::open::<N>(&t, decl.name)?;
    let (mut node, resume) = new_node::<N>(h, decl)?;
    // a restart's snapshot, for the record at its first release
    let mut restarted = h
        .restore_of(decl.name)
        .map(|r| (decl.name, r.resume_tick, r.state.clone()));
    let fresh_start = restarted.is_none();
    let mut outside = super::outside::Outside::open(&node, &t, decl.name)?;
    let mut sends = Sends::<N>::new(h, decl, fresh_start);
    let delay = JobDelay::of(h, decl);
    let own = h.schedule.id(decl.name)?.0;
    let progress = Progress::new(&t, decl.name)?;
    h.apply_rt(decl.name)?;
    // which loops are due at each release: cursors over every loop's releases
    let loops = h.schedule.loops().len();
    let mut due = vec![false; loops];
    let mut cursors: Vec<Releases> = (0..loops).map(|l| h.schedule.releases(LoopId(l))).collect();
    let connect = || {
        N::In::connect_in(&ins);
        N::Out::refresh(&outs);
        state.update_connections();
        outside.connect();
    };
    h.loop_ready(decl.name, node.heap_bytes(), connect, &progress)?;
    let result = h.run_loop(progress, decl.name, resume, |r, progress| {
        let k = r.tick;
        act_injected(h, decl.name, k)?;
        if let Some(e) = restarted.take() {
            record_restart(h, e, k);
        }
        sends.begin(&mut node, &mut outs, &mut state, k)?;
        if decl.lead_ticks > 0 && k + decl.lead_ticks > h.last_tick {
            // its step would only make samples past the flight
            return Ok(());
        }
        if sends.skipped(h, decl, k) {
            mark_due(&mut due, &mut cursors, k);
            return Ok(state.publish(&node, cursors[own].next_tick())?);
        }
        {
            let outs = &outs;
            let state = &state;
            let mut between = || {
                // a restarted consumer gets its history from waiting producers;
                // at the heartbeat's pace, since a connection update that meets
                // a dead subscriber not yet cleaned up costs milliseconds
                if progress.beat() {
                    N::Out::refresh(outs);
                    state.update_connections();
                }
                signals::stop_requested()
            };
            N::In::wait_in(&mut ins, h, r, k, &mut between)?;
        }
        sends.answered(k);
        mark_due(&mut due, &mut cursors, k);
        outside.offer(h, &mut node, k)?;
        let ctx = TickCtx::new(k, &due);
        let mut loans = N::Out::loan(&mut outs)?;
        node.step(&ctx, N::In::in_refs(&ins), N::Out::loan_muts(&mut loans));
        N::In::stepped(&mut ins, node.used_flagged())?;
        delay.wait(k);
        let next = cursors[own].next_tick();
        if !sends.made((h, decl, LoopId(own)), r, next, (&mut outs, loans))? {
            state.publish(&node, if decl.lead_ticks == 0 { k + 1 } else { next })?;
        }
        // after the snapshot that holds what it answers (a parameter set):
        // a ground station never hears of a change a restart would lose
        outside.deliver(&mut node, k)?;
        Ok(())
    });
    outside.report();
    N::In::record_in(&ins, h, decl.name)?;
    if let Some(rt) = sends.round_trip {
        h.record_end_to_end(&rt)?;
    }
    result
}
