//! What real-time settings the group would get, asked of each service binary.

use hoverguard_runtime::rt::{self, Refusal, RtReport, Setting};
use hoverguard_services::graph::Graph;
use hoverguard_services::process::binary_dir;
use hoverguard_services::scenario::Scenario;

/// What the group would get: the settings in force, and each refusal with
/// the services it applies to (none: the launcher's own).
pub struct GroupProbe {
    pub report: RtReport,
    pub refused: Vec<(Refusal, Vec<&'static str>)>,
    /// How many service binaries were asked.
    pub services: usize,
}

impl GroupProbe {
    /// One line per refusal, naming whom it concerns.
    pub fn lines(&self) -> Vec<String> {
        self.refused
            .iter()
            .map(|(r, names)| match names.len() {
                0 => r.to_string(),
                n if n == self.services => format!("{r} [every service]"),
                _ => format!("{r} [{}]", names.join(", ")),
            })
            .collect()
    }

    /// The line of the first refusal that denies `s`.
    pub fn line(&self, s: Setting) -> Option<String> {
        self.refused
            .iter()
            .position(|(r, _)| r.denies(s))
            .map(|i| self.lines()[i].clone())
    }
}

/// The real-time settings the group would get. The launcher holds
/// /dev/cpu_dma_latency itself; SCHED_FIFO, pinning and the memory lock are
/// the services', so each service binary is asked (`--probe-rt`): file
/// capabilities set by `setcap` belong to one binary, not to the launcher.
pub fn probe_group(s: &Scenario, g: &Graph) -> GroupProbe {
    let cpu = s.timing.pin_cpu();
    let prio = g
        .nodes
        .iter()
        .map(|n| g.priority(s, n))
        .max()
        .unwrap_or(s.timing.fifo_priority_fast);
    let own = rt::probe(None, prio);
    let mut report = RtReport {
        sched_fifo: Some(prio),
        mlockall: true,
        cpu: Some(cpu),
        cpu_dma_latency_zero: own.cpu_dma_latency_zero,
        refused: Vec::new(),
    };
    let mut refused: Vec<(Refusal, Vec<&'static str>)> = own
        .refused
        .into_iter()
        .filter(|r| matches!(r, Refusal::CpuDmaLatency { .. }))
        .map(|r| (r, Vec::new()))
        .collect();
    let dir = binary_dir();
    let services = g.stop_order(s);
    // each service is asked for its highest priority on each of its CPUs
    let asks: Vec<(&'static str, i32, usize)> = g
        .services(s)
        .into_iter()
        .flat_map(|(name, nodes)| {
            let prio = nodes.iter().map(|n| g.priority(s, n)).max().unwrap_or(prio);
            let mut cpus: Vec<usize> = nodes.iter().map(|n| g.cpu(s, n)).collect();
            cpus.sort_unstable();
            cpus.dedup();
            cpus.into_iter().map(move |c| (name, prio, c))
        })
        .collect();
    for &(n, prio, cpu) in &asks {
        let path = dir.join(n);
        let probe = |reason: String| Refusal::Probe {
            binary: path.display().to_string(),
            reason,
        };
        let got = std::process::Command::new(&path)
            .args(["--probe-rt", &prio.to_string(), &cpu.to_string()])
            .stdin(std::process::Stdio::null())
            .output()
            .map_err(|e| probe(e.to_string()))
            .and_then(|o| {
                serde_json::from_slice::<RtReport>(&o.stdout)
                    .map_err(|e| probe(format!("its answer is not a report: {e}")))
            });
        let theirs = match got {
            Ok(r) => {
                if r.sched_fifo.is_none() {
                    report.sched_fifo = None;
                }
                report.mlockall &= r.mlockall;
                if r.cpu.is_none() {
                    report.cpu = None;
                }
                r.refused
                    .into_iter()
                    .filter(|w| !matches!(w, Refusal::CpuDmaLatency { .. }))
                    .collect()
            }
            Err(e) => {
                report.sched_fifo = None;
                report.mlockall = false;
                report.cpu = None;
                vec![e]
            }
        };
        for w in theirs {
            match refused.iter_mut().find(|(x, _)| *x == w) {
                Some((_, v)) if !v.contains(&n) => v.push(n),
                Some(_) => {}
                None => refused.push((w, vec![n])),
            }
        }
    }
    report.refused = refused.iter().map(|(r, _)| r.clone()).collect();
    GroupProbe {
        report,
        refused,
        services: services.len(),
    }
}
