//! A launch's end: the summary and exit code of a failed or stopped flight,
//! or the timing, verdicts, results and figures of a whole one, and the
//! trace and `flight.mcap` closed.

use super::attribution::Flown;
use super::flight::{Ended, Launch};
use super::results::{
    log_tail, mcap_attachments, print_results, read_timing, EndedSummary, LaunchSummary,
    ServiceEntry, SupervisionSummary,
};
use crate::report::verdicts;
use crate::{campaign, plots, report};
use anyhow::Result;
use hoverguard_runtime::group;
use hoverguard_schemas::SCHEMA_VERSION;
use hoverguard_services::sim::{FlightResult, Scorer};

impl Launch<'_> {
    /// The report: a failed or stopped flight's summary and exit code, or
    /// the flight's timing, verdicts, results and figures.
    pub(super) fn report(mut self, ended: Ended) -> Result<i32> {
        let keeper = self.keeper.take();
        let r = self.report_ended(ended);
        // the keeper lets go of the lock and the run's memory only now
        if let Some(k) = keeper {
            let _ = k.done();
        }
        r
    }

    fn report_ended(mut self, ended: Ended) -> Result<i32> {
        let entries = self.entries();
        let supervision = SupervisionSummary::of(&self.sup.counts, &[]);
        if let Some(f) = ended.failure {
            // what is written of the trace stays; its end is where the flight stopped
            self.close_streams();
            // an I/O error here is reported after the failure, never instead of it
            let written = self.write_ended(format!("failed: {}", f.why), &entries, &supervision);
            eprintln!("error: {}", f.why);
            for e in &entries {
                eprintln!("  {}  (log: {})", e.exit, e.log);
            }
            if let Some(first) = self.exits.iter().find(|e| !e.ok()) {
                let log = self.a.out.join("logs").join(format!("{}.log", first.name));
                if let Some(tail) = log_tail(&log) {
                    eprintln!("  last lines of {}.log:\n{tail}", first.name);
                }
            }
            if let Err(e) = written {
                eprintln!("error: also: {e:#}");
            }
            return Ok(f.code);
        }
        if let Some(sig) = ended.stopped_by {
            self.close_streams();
            let why = format!("stopped by {}", group::signal_name(sig));
            self.write_ended(why.clone(), &entries, &supervision)?;
            eprintln!("launch: {why}; every service ended");
            return Ok(128 + sig);
        }
        self.report_results(entries)
    }

    /// Ends the trace and the MCAP, and drops the launcher's subscribers.
    fn close_streams(&mut self) {
        if let Some(mut io) = self.io.take() {
            let _ = io.mon.finish();
            io.mon.close_mcap(&self.a.out, &[]);
        }
    }

    fn write_ended(
        &self,
        outcome: String,
        entries: &[ServiceEntry],
        supervision: &SupervisionSummary,
    ) -> Result<()> {
        let e = EndedSummary {
            scenario: &self.a.scenario.name,
            controller: self.a.law.name(),
            seed: self.a.seed,
            rng: self.a.rng,
            schema_version: SCHEMA_VERSION,
            run: &self.setup.run,
            outcome,
            iceoryx2_root: self.setup.space.dir().display().to_string(),
            services: entries,
            realtime: self.realtime(),
            supervision,
        };
        report::write_json(&self.a.out.join("summary.json"), &e)
    }

    /// A completed flight: scored, summarised, drawn and printed.
    fn report_results(mut self, entries: Vec<ServiceEntry>) -> Result<i32> {
        let (a, s, out) = (self.a, &self.a.scenario, &self.a.out);
        let timing = read_timing(out, &self.services)?;
        let supervision = SupervisionSummary::of(&self.sup.counts, &timing);
        let flown = Flown::new(&self.sched, self.clock.epoch_ns, a.time_scale);
        // an attaching supervisor watched nothing: the loops' records alone
        let misses = Some(match self.watch.take() {
            Some(w) => w.finish(&flown, &timing)?,
            None => super::attribution::Attribution::of_records(&flown, &timing),
        });
        let host = |period| {
            misses
                .as_ref()
                .map_or(0, |m| m.host_misses(&timing, period))
        };
        let outside = self.graph.nodes.iter().filter(|n| n.outside);
        let outside: Vec<&str> = outside.map(|n| n.name).collect();
        let verdict = verdicts(&timing, &host, &outside);
        let mut io = self.io.take().expect("open");
        let rows = io.mon.finish()?.to_vec();
        let mut scorer = Scorer::new(s);
        for k in 0..rows.len() as u64 {
            let t = io
                .mon
                .score_inputs(k)
                .ok_or_else(|| anyhow::anyhow!("the monitor lost tick {k}"))?;
            scorer.push(k, t);
        }
        let (rmse, detection) = scorer.finish(&io.mon.episodes.episodes());
        let flight = FlightResult {
            law: a.law,
            seed: a.seed,
            rmse,
            detection,
            trace: None,
            published: None,
        };
        let mut summary = campaign::summarise(s, &[a.law], &[a.seed], a.rng, vec![vec![flight]]);
        summary.elapsed_s = s.duration_s;
        plots::write_figures(out, &[(a.law.name(), &rows)], s.detector.j_th)?;
        crate::report::write_tum(out, "", &rows, s.tick_s())?;
        let launch_summary = LaunchSummary {
            scenario: &s.name,
            controller: a.law.name(),
            seed: a.seed,
            rng: a.rng,
            duration_s: s.duration_s,
            run: &self.setup.run,
            epoch_ns: self.clock.epoch_ns,
            schema_version: SCHEMA_VERSION,
            time_scale: a.time_scale,
            iceoryx2_root: self.setup.space.dir().display().to_string(),
            services: entries,
            realtime: self.realtime(),
            supervision,
            timing,
            verdict: verdict.clone(),
            misses,
            received: io.mon.received(),
            mcap: a.mcap.then_some("flight.mcap"),
            mcap_failed: io.mon.mcap_failed().map(str::to_string),
            flight: &summary,
        };
        report::write_json(&out.join("summary.json"), &launch_summary)?;
        let mcap_bytes = io.mon.close_mcap(out, &mcap_attachments(out));
        drop(io);
        if a.json {
            println!("{}", serde_json::to_string_pretty(&launch_summary)?);
        } else {
            print_results(a.time_scale, out, &launch_summary, &verdict, &summary);
            if let Some(b) = mcap_bytes {
                eprintln!("flight.mcap: {:.2} MB", b as f64 / 1e6);
            }
        }
        Ok(0)
    }
}
