//! The arguments `runtime`'s commands share: `--controller`, `--seeds`,
//! `--lanes`, the refusal of a lockstep run's outside input, and `Usage`,
//! the bad input that exits 2. The bottom of the binary: every command may
//! use it.

use clap::ValueEnum;
use hoverguard_runtime::lanes::Lanes;
use hoverguard_services::check::ScenarioError;
use hoverguard_services::ftc_control::Law;
use hoverguard_services::scenario::Scenario;

/// `--controller` of `sim`: one law, a list, or `all` of them.
#[derive(Clone, Debug)]
pub(crate) enum Laws {
    One(Law),
    Some(Vec<Law>),
    All,
}

pub(crate) fn parse_lanes(s: &str) -> Result<Lanes, String> {
    Lanes::parse(s)
        .map(|l| l.unwrap_or_else(Lanes::detect))
        .map_err(|e| e.to_string())
}

pub(crate) fn parse_laws(s: &str) -> Result<Laws, String> {
    if s == "all" {
        return Ok(Laws::All);
    }
    let mut laws = Vec::new();
    for part in s.split(',').map(str::trim) {
        let l = Law::from_str(part, false).map_err(|_| {
            let names: Vec<&str> = Law::ALL.iter().map(|l| l.name()).collect();
            format!(
                "`{part}`: expected {} (or a list of them), or all",
                names.join(", ")
            )
        })?;
        if laws.contains(&l) {
            return Err(format!("`{s}`: {} twice", l.name()));
        }
        laws.push(l);
    }
    Ok(match laws.as_slice() {
        [l] => Laws::One(*l),
        _ => Laws::Some(laws),
    })
}

pub(crate) fn parse_seeds(s: &str) -> Result<std::ops::Range<u64>, String> {
    let (a, b) = s
        .split_once("..")
        .ok_or_else(|| format!("`{s}`: expected A..B, e.g. 0..200"))?;
    let a: u64 = a
        .trim()
        .parse()
        .map_err(|_| format!("`{s}`: `{a}` is not a seed"))?;
    let b: u64 = b
        .trim()
        .parse()
        .map_err(|_| format!("`{s}`: `{b}` is not a seed"))?;
    if a >= b {
        return Err(format!(
            "`{s}`: the range is empty (B is excluded, as in Rust)"
        ));
    }
    Ok(a..b)
}

/// Bad input: reported with exit status 2.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct Usage(pub String);

/// A lockstep run has no outside: the `external` vision source is refused.
pub(crate) fn refuse_outside(s: &Scenario, origin: &str, cmd: &str) -> Result<(), ScenarioError> {
    if s.slam.source == hoverguard_services::slam::SlamSource::External {
        return Err(hoverguard_services::check::Check::new(origin)
            .at("slam")
            .bad(
                "source",
                format!(
                    "\"external\" takes poses from a SLAM running beside the flight, \
                     which `{cmd}` (lockstep) does not have: fly it with `runtime launch`, \
                     fly a launch's recorded datagrams with `--inputs DIR`, \
                     or record its poses and use \"replay\""
                ),
            ));
    }
    Ok(())
}

impl Laws {
    pub(crate) fn list(&self) -> Vec<Law> {
        match self {
            Laws::One(l) => vec![*l],
            Laws::Some(v) => v.clone(),
            Laws::All => Law::ALL.to_vec(),
        }
    }
}
