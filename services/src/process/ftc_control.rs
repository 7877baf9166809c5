//! `ftc_control`: two periodic threads in one process. The outer thread runs
//! the law of eq. 17 (PD, FTC1 or FTC2) at the outer rate; the inner thread
//! runs the PI of eq. 19 every tick. v_ref passes from outer to inner through
//! a tick-tagged cell (`runtime::handoff`) (atomics; the writer never blocks, the reader
//! parks rather than spins): the inner loop of an outer tick k uses the v_ref
//! of tick k, as in the lockstep order.

use super::{Ctx, Input};
use crate::fault_detection::FaultStatus;
use crate::ftc_control::{InnerInput, InnerPi, Mode, OuterInput, OuterLaw, OuterOutput};
use crate::sim::{LOOP_INNER, LOOP_OUTER};
use anyhow::{anyhow, Result};
use hoverguard_runtime::clock::monotonic_ns;
use hoverguard_runtime::handoff::{tick_cell, CellReader, CellWriter, Handoff};
use hoverguard_runtime::periodic::Release;
use hoverguard_runtime::signals;
use hoverguard_runtime::transport::{LatePolicy, TransportError};
use hoverguard_schemas::{
    AltimeterSample, FaultStatusSample, PlantTruth, ThrustCommand, VelocityReference, VisionPose,
};

/// OuterOutput as the words of the handoff cell.
fn to_words(o: &OuterOutput) -> [u64; 5] {
    [
        o.v_ref.to_bits(),
        o.u_pd.to_bits(),
        o.e.to_bits(),
        o.sliding_surface.to_bits(),
        o.mode as u64,
    ]
}

fn from_words(w: [u64; 5]) -> Result<OuterOutput, crate::ftc_control::UnknownMode> {
    let mode = Mode::try_from(w[4])?;
    Ok(OuterOutput {
        v_ref: f64::from_bits(w[0]),
        u_pd: f64::from_bits(w[1]),
        e: f64::from_bits(w[2]),
        sliding_surface: f64::from_bits(w[3]),
        mode,
    })
}

pub fn run(ctx: &Ctx) -> Result<()> {
    // the inner loop runs on this thread; the outer thread wakes it
    let (tx, rx) = tick_cell::<5>(Some(std::thread::current()));
    std::thread::scope(|scope| {
        let outer = std::thread::Builder::new()
            .name("outer".into())
            .stack_size(hoverguard_runtime::rt::THREAD_STACK_BYTES)
            .spawn_scoped(scope, move || {
                let r = outer_loop(ctx, tx);
                if r.is_err() {
                    signals::request_stop();
                }
                r
            })
            .map_err(|e| anyhow!("cannot start the outer thread: {e}"))?;
        let inner = inner_loop(ctx, &rx);
        if inner.is_err() {
            signals::request_stop();
        }
        let outer = outer
            .join()
            .map_err(|_| anyhow!("the outer thread panicked"))?;
        // report the first real failure; a stop caused by the other thread is secondary
        match (inner, outer) {
            (Err(e), _) if !is_stop(&e) => Err(e),
            (_, Err(e)) if !is_stop(&e) => Err(e),
            (Err(e), _) | (_, Err(e)) => Err(e),
            _ => Ok(()),
        }
    })
}

fn is_stop(e: &anyhow::Error) -> bool {
    matches!(
        e.downcast_ref::<TransportError>(),
        Some(TransportError::Stopped { .. })
    )
}

fn outer_loop(ctx: &Ctx, mut tx: CellWriter<5>) -> Result<()> {
    ctx.apply_rt("outer", false)?;
    let s = &ctx.scenario;
    let t = ctx.transport("outer")?;
    let mut pose = Input::<VisionPose>::new(&t)?;
    let mut status = Input::<FaultStatusSample>::new(&t)?;
    let mut alt = Input::<AltimeterSample>::new(&t)?;
    let mut vref = t.publisher::<VelocityReference>()?;
    let mut law = OuterLaw::new(
        s.outer.clone(),
        ctx.law,
        s.tick_ns,
        s.outer_period_ns as f64 / 1e9,
    );
    let tick_s = s.tick_s();
    let result = ctx.run_loop(&t, LOOP_OUTER, |r| {
        let k = r.tick;
        let v = pose.get(ctx, r, k)?;
        let st = status.get(ctx, r, k)?;
        let a = alt.get(ctx, r, k)?;
        let out = law.step(OuterInput {
            tick: k,
            y_v: v.y_v,
            feedback_age_s: k.saturating_sub(v.capture_tick) as f64 * tick_s,
            status: FaultStatus {
                r1: st.r1,
                r2: st.r2,
                j_eval: st.j_eval,
                fault: st.fault != 0,
            },
            dy_r: a.shared[1],
        });
        tx.publish(k, to_words(&out));
        let sample = VelocityReference {
            v_ref: out.v_ref,
            u_pd: out.u_pd,
            e: out.e,
            sliding_surface: out.sliding_surface,
            mode: out.mode as u8,
            ..Default::default()
        };
        vref.publish(k, sample)?;
        Ok(())
    });
    ctx.record_stream("outer", &pose)?;
    ctx.record_stream("outer", &status)?;
    ctx.record_stream("outer", &alt)?;
    result
}

/// The v_ref of outer tick `k` from the outer thread, under the same late
/// policy as the streams. Returns whether it came after the deadline.
fn recv_vref(
    ctx: &Ctx,
    rx: &CellReader<5>,
    r: &Release,
    k: u64,
    current: &mut OuterOutput,
) -> Result<bool> {
    let policy = ctx.policy(r);
    let limit = match policy {
        LatePolicy::Hold => r.deadline_ns,
        LatePolicy::Wait { give_up_ns } => give_up_ns,
    };
    match rx.wait_for(k, limit, &signals::stop_requested) {
        Handoff::Ready(w) => {
            *current = from_words(w)?;
            Ok(monotonic_ns() > r.deadline_ns)
        }
        Handoff::Lost { oldest } => match policy {
            LatePolicy::Hold => Ok(true),
            LatePolicy::Wait { .. } => Err(anyhow!(
                "v_ref of outer tick {k} was overwritten (oldest held: tick {oldest})"
            )),
        },
        Handoff::Stopped => Err(TransportError::Stopped {
            stream: "v_ref (in-process)",
        }
        .into()),
        Handoff::TimedOut => match policy {
            // keep the v_ref in force and go on
            LatePolicy::Hold => Ok(true),
            LatePolicy::Wait { .. } => Err(TransportError::Silent {
                stream: "v_ref (in-process)",
                tick: k,
                waited_ms: (monotonic_ns() - r.woke_ns) / 1_000_000,
            }
            .into()),
        },
    }
}

fn inner_loop(ctx: &Ctx, rx: &CellReader<5>) -> Result<()> {
    ctx.apply_rt("inner", true)?;
    let s = &ctx.scenario;
    let t = ctx.transport("inner")?;
    let mut alt = Input::<AltimeterSample>::new(&t)?;
    let mut truth = Input::<PlantTruth>::new(&t)?;
    let mut thrust = t.publisher::<ThrustCommand>()?;
    let mut pi = InnerPi::new(s.inner.clone(), s.tick_s(), s.plant.z0);
    let lowpass = s.plant.vref_filter_tau > 0.0;
    let outer_id = ctx.schedule.id(LOOP_OUTER).expect("outer loop");
    let mut outer = OuterOutput {
        mode: Mode::Nominal,
        ..Default::default()
    };
    let mut vref_late = 0u64;
    let result = ctx.run_loop(&t, LOOP_INNER, |r| {
        let k = r.tick;
        if ctx.schedule.is_due(outer_id, k) {
            vref_late += recv_vref(ctx, rx, r, k, &mut outer)? as u64;
        }
        let a = alt.get(ctx, r, k)?;
        // the plant owns the low-pass x_f; its value at t_k is in truth(k)
        let v_cmd = if lowpass {
            truth.get(ctx, r, k)?.x_f
        } else {
            outer.v_ref
        };
        let o = pi.step(InnerInput {
            y_range: a.y_range,
            v_cmd,
        });
        thrust.publish(
            k,
            ThrustCommand {
                u_z: o.u_z,
                u_v: o.u_v,
                v_ref: outer.v_ref,
                ..Default::default()
            },
        )?;
        Ok(())
    });
    if vref_late > 0 {
        eprintln!("ftc_control: v_ref came late on {vref_late} outer ticks");
    }
    ctx.record_stream("inner", &alt)?;
    ctx.record_stream("inner", &truth)?;
    result
}
