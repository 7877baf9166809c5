//! Shards of a campaign or a sweep, and their exact merge.
//!
//! Shard i of n (0 ≤ i < n) of the L items A..A+L (seeds, or grid points)
//! is A + ⌊i·L/n⌋ .. A + ⌊(i+1)·L/n⌋: contiguous, sizes differing by at most
//! one, empty when n > L. The split is fixed, so a shard can be flown again
//! anywhere and give the same file.

use crate::args::Usage;
use crate::summary::ShardInfo;
use crate::summary::{summarise_meta, Meta, Provenance, Summary};
use anyhow::{Context, Result};
use clap::ValueEnum;
use hoverguard_services::ftc_control::Law;
use hoverguard_services::rng::RngKind;
use hoverguard_services::scenario::PaperRmse;
use hoverguard_services::sim::{Detection, FlightResult};
use serde::Deserialize;
use std::collections::BTreeMap;
use std::ops::Range;
use std::path::{Path, PathBuf};

/// `--shard`: an index and a count, or `auto` (from a job array's environment).
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum ShardSpec {
    Index {
        index: u64,
        count: u64,
    },
    /// `auto`, or `auto/N` where the environment gives no count.
    Auto {
        count: Option<u64>,
    },
}

pub fn parse_spec(s: &str) -> Result<ShardSpec, String> {
    let count = |c: &str| -> Result<u64, String> {
        match c.trim().parse::<u64>() {
            Ok(n) if n >= 1 => Ok(n),
            _ => Err(format!("`{s}`: the count `{c}` must be a whole number ≥ 1")),
        }
    };
    if s == "auto" {
        return Ok(ShardSpec::Auto { count: None });
    }
    if let Some(c) = s.strip_prefix("auto/") {
        return Ok(ShardSpec::Auto {
            count: Some(count(c)?),
        });
    }
    let (i, n) = s
        .split_once('/')
        .ok_or_else(|| format!("`{s}`: expected I/N (0 ≤ I < N), auto or auto/N"))?;
    let n = count(n)?;
    let i: u64 = i
        .trim()
        .parse()
        .map_err(|_| format!("`{s}`: the index `{i}` is not a whole number"))?;
    if i >= n {
        return Err(format!("`{s}`: the index must be below the count (0..{n})"));
    }
    Ok(ShardSpec::Index { index: i, count: n })
}

/// The shard's index and count, `auto` read from `env` (a job array's variables).
pub fn resolve(spec: &ShardSpec, env: &dyn Fn(&str) -> Option<String>) -> Result<ShardInfo, Usage> {
    let num = |var: &str| -> Result<Option<u64>, Usage> {
        match env(var) {
            None => Ok(None),
            Some(v) => v
                .trim()
                .parse::<u64>()
                .map(Some)
                .map_err(|_| Usage(format!("--shard auto: {var}=`{v}` is not a whole number"))),
        }
    };
    let given = match spec {
        ShardSpec::Index { index, count } => {
            return Ok(ShardInfo {
                index: *index,
                count: *count,
                from: "flag".into(),
            })
        }
        ShardSpec::Auto { count } => *count,
    };
    let (index, count, from) = if let Some(id) = num("SLURM_ARRAY_TASK_ID")? {
        // Slurm numbers tasks as the array was given (--array=1-4, or 0-30:10)
        let min = num("SLURM_ARRAY_TASK_MIN")?.unwrap_or(0);
        let step = num("SLURM_ARRAY_TASK_STEP")?.unwrap_or(1).max(1);
        let n = num("SLURM_ARRAY_TASK_COUNT")?;
        if id < min || (id - min) % step != 0 {
            return Err(Usage(format!(
                "--shard auto: SLURM_ARRAY_TASK_ID={id} is not min {min} + k·step {step}"
            )));
        }
        let n = match (n, given) {
            (Some(n), Some(g)) if n != g => {
                return Err(Usage(format!(
                    "--shard auto/{g}: SLURM_ARRAY_TASK_COUNT says {n}"
                )))
            }
            (Some(n), _) | (None, Some(n)) => n,
            (None, None) => {
                return Err(Usage(
                    "--shard auto: SLURM_ARRAY_TASK_ID is set but not SLURM_ARRAY_TASK_COUNT; give --shard auto/N".into(),
                ))
            }
        };
        ((id - min) / step, n, "slurm")
    } else if let Some(i) = num("JOB_COMPLETION_INDEX")? {
        let n = given.ok_or_else(|| {
            Usage("--shard auto: a Kubernetes indexed Job gives no count; give --shard auto/N (N = .spec.completions)".into())
        })?;
        (i, n, "kubernetes")
    } else if let Some(i) = num("AWS_BATCH_JOB_ARRAY_INDEX")? {
        let n = given.ok_or_else(|| {
            Usage(
                "--shard auto: AWS Batch gives no count; give --shard auto/N (N = the array size)"
                    .into(),
            )
        })?;
        (i, n, "aws-batch")
    } else {
        return Err(Usage(
            "--shard auto: no job array index in the environment \
             (SLURM_ARRAY_TASK_ID, JOB_COMPLETION_INDEX or AWS_BATCH_JOB_ARRAY_INDEX); give --shard I/N"
                .into(),
        ));
    };
    if index >= count {
        return Err(Usage(format!(
            "--shard auto: index {index} (from {from}) is not below the count {count}"
        )));
    }
    Ok(ShardInfo {
        index,
        count,
        from: from.into(),
    })
}

/// Shard `index` of `count` of `items`: the documented split.
pub fn split(items: Range<u64>, index: u64, count: u64) -> Range<u64> {
    let len = (items.end - items.start) as u128;
    let at = |k: u64| items.start + (k as u128 * len / count as u128) as u64;
    at(index)..at(index + 1)
}

/// Sorted items as compact ranges: `3..5, 9..10`.
pub fn ranges(items: &[u64]) -> String {
    let mut out: Vec<String> = Vec::new();
    let mut i = 0;
    while i < items.len() {
        let mut j = i;
        while j + 1 < items.len() && items[j + 1] == items[j] + 1 {
            j += 1;
        }
        out.push(format!("{}..{}", items[i], items[j] + 1));
        i = j + 1;
    }
    out.join(", ")
}

/// A result file's `kind`: `sweep`, `campaign-sums`, or none (a per-seed
/// campaign), naming the file when it is no JSON.
pub fn file_kind(path: &Path) -> Result<Option<String>> {
    #[derive(Deserialize)]
    struct Kind {
        kind: Option<String>,
    }
    let k: Kind = read_result(path, "JSON")?;
    Ok(k.kind)
}

/// A result file, `what` (e.g. "a sweep's JSON"), read and parsed; a
/// refusal names the file.
pub fn read_result<T: serde::de::DeserializeOwned>(path: &Path, what: &str) -> Result<T> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| Usage(format!("{}: cannot read: {e}", path.display())))?;
    Ok(serde_json::from_str(&text)
        .map_err(|e| Usage(format!("{}: not {what}: {e}", path.display())))?)
}

/// A result file's `kind` is `want`, or the file is refused as not `what`.
pub fn check_kind(path: &Path, what: &str, kind: &str, want: &str) -> Result<()> {
    if kind == want {
        return Ok(());
    }
    let why = format!("its kind is `{kind}`, not `{want}`");
    Err(Usage(format!("{}: not {what}: {why}", path.display())).into())
}

/// A campaign shard's file name in `--out`.
pub fn campaign_file(dir: &Path, s: &ShardInfo) -> PathBuf {
    dir.join(format!("shard-{}-of-{}.json", s.index, s.count))
}

#[derive(Deserialize)]
struct RmseFile {
    per_seed: Vec<Option<f64>>,
}

#[derive(Deserialize)]
struct ControllerFile {
    rmse: RmseFile,
    per_seed_detection: Vec<Detection>,
}

/// What a merge needs of a campaign's JSON (a shard's, or a whole run's).
#[derive(Deserialize)]
pub struct CampaignFile {
    scenario: String,
    rng: RngKind,
    pub seeds: Vec<u64>,
    rmse_window_s: [f64; 2],
    controllers: BTreeMap<String, ControllerFile>,
    paper: Option<PaperRmse>,
    pub provenance: Provenance,
}

/// Reads a campaign's JSON, naming the file and what is wrong.
pub fn read_campaign(path: &Path) -> Result<CampaignFile> {
    let f: CampaignFile = read_result(path, "a campaign's JSON (`runtime sim --seeds … --json`)")?;
    for law in &f.provenance.laws {
        let c = f.controllers.get(law).ok_or_else(|| {
            Usage(format!(
                "{}: controllers has no `{law}`, which provenance.laws names",
                path.display()
            ))
        })?;
        if c.rmse.per_seed.len() != f.seeds.len() || c.per_seed_detection.len() != f.seeds.len() {
            return Err(Usage(format!(
                "{}: controllers.{law} has {} RMSE and {} detection values for {} seeds",
                path.display(),
                c.rmse.per_seed.len(),
                c.per_seed_detection.len(),
                f.seeds.len()
            ))
            .into());
        }
    }
    Ok(f)
}

/// Checks that `files` are shards of one campaign (`what` names the
/// provenance), and that their items partition `0..total` or the campaign's
/// range exactly; returns, per item in order, (file, position in it).
pub fn partition(
    names: &[PathBuf],
    provs: &[&Provenance],
    items: &[&[u64]],
    range: Range<u64>,
    what: &str,
) -> Result<Vec<(usize, usize)>, Usage> {
    same_campaign(names, provs, what)?;
    let mut owner: BTreeMap<u64, (usize, usize)> = BTreeMap::new();
    let mut dup: BTreeMap<(usize, usize), Vec<u64>> = BTreeMap::new();
    let mut outside: Vec<(usize, u64)> = Vec::new();
    for (f, list) in items.iter().enumerate() {
        for (pos, &x) in list.iter().enumerate() {
            if !range.contains(&x) {
                outside.push((f, x));
            } else if let Some(&(g, _)) = owner.get(&x) {
                dup.entry((g, f)).or_default().push(x);
            } else {
                owner.insert(x, (f, pos));
            }
        }
    }
    if let Some(&(f, x)) = outside.first() {
        return Err(Usage(format!(
            "merge: {} holds {x}, outside the {what}'s {}..{}",
            names[f].display(),
            range.start,
            range.end
        )));
    }
    if let Some(((g, f), xs)) = dup.iter().next() {
        let mut xs = xs.clone();
        xs.sort_unstable();
        return Err(Usage(format!(
            "merge: {} of the {what} are in both {} and {}",
            ranges(&xs),
            names[*g].display(),
            names[*f].display()
        )));
    }
    let missing: Vec<u64> = range.clone().filter(|x| !owner.contains_key(x)).collect();
    if !missing.is_empty() {
        return Err(Usage(format!(
            "merge: {} of the {what}'s {}..{} are in no file",
            ranges(&missing),
            range.start,
            range.end
        )));
    }
    Ok(owner.into_values().collect())
}

/// Checks that `files` are of one campaign: the provenance `provs` of each
/// equals the first's (`what` names it in the error).
pub fn same_campaign(names: &[PathBuf], provs: &[&Provenance], what: &str) -> Result<(), Usage> {
    if names.is_empty() {
        return Err(Usage("merge: give at least one file".into()));
    }
    let first = provs[0];
    for (k, p) in provs.iter().enumerate().skip(1) {
        let mismatch = if p.scenario_hash != first.scenario_hash {
            Some(format!(
                "scenario hash {}, against {} (another scenario, or other --set)",
                p.scenario_hash, first.scenario_hash
            ))
        } else if p.laws != first.laws {
            Some(format!(
                "laws {}, against {}",
                p.laws.join(","),
                first.laws.join(",")
            ))
        } else if p.generator != first.generator {
            Some(format!(
                "generator {:?}, against {:?}",
                p.generator, first.generator
            ))
        } else if p.commit != first.commit {
            Some(format!(
                "commit {}, against {} (another build)",
                p.commit, first.commit
            ))
        } else if p.campaign_seeds != first.campaign_seeds {
            Some(format!(
                "campaign seeds {}..{}, against {}..{}",
                p.campaign_seeds[0],
                p.campaign_seeds[1],
                first.campaign_seeds[0],
                first.campaign_seeds[1]
            ))
        } else {
            None
        };
        if let Some(m) = mismatch {
            return Err(Usage(format!(
                "merge: {} is not of the {what} {} is: {m}",
                names[k].display(),
                names[0].display()
            )));
        }
    }
    Ok(())
}

/// The summary of the whole campaign that `paths` are shards of: exactly the
/// unsharded run's, but for `threads`, `elapsed_s` and `shard`.
pub fn merge_campaign(paths: &[PathBuf]) -> Result<Summary> {
    let t0 = std::time::Instant::now();
    let files: Vec<CampaignFile> = paths
        .iter()
        .map(|p| read_campaign(p))
        .collect::<Result<_>>()?;
    let provs: Vec<&Provenance> = files.iter().map(|f| &f.provenance).collect();
    let items: Vec<&[u64]> = files.iter().map(|f| f.seeds.as_slice()).collect();
    let [a, b] = files
        .first()
        .map_or([0, 0], |f| f.provenance.campaign_seeds);
    let order = partition(paths, &provs, &items, a..b, "campaign")?;
    let first = &files[0];
    let laws: Vec<Law> = first
        .provenance
        .laws
        .iter()
        .map(|n| {
            Law::from_str(n, false).map_err(|_| {
                Usage(format!(
                    "{}: provenance.laws: `{n}` is not a law",
                    paths[0].display()
                ))
            })
        })
        .collect::<Result<_, _>>()?;
    let mut seeds = Vec::with_capacity(order.len());
    let mut results = Vec::with_capacity(order.len());
    for (f, pos) in order {
        let file = &files[f];
        let seed = file.seeds[pos];
        seeds.push(seed);
        results.push(
            laws.iter()
                .map(|law| {
                    let c = &file.controllers[law.name()];
                    FlightResult {
                        law: *law,
                        seed,
                        rmse: c.rmse.per_seed[pos].unwrap_or(f64::NAN),
                        detection: c.per_seed_detection[pos].clone(),
                        trace: None,
                        published: None,
                    }
                })
                .collect(),
        );
    }
    let meta = Meta {
        scenario: first.scenario.clone(),
        rmse_window_s: first.rmse_window_s,
        paper: first.paper.clone(),
        provenance: first.provenance.clone(),
    };
    let mut s = summarise_meta(&meta, &laws, &seeds, first.rng, results);
    s.elapsed_s = t0.elapsed().as_secs_f64();
    Ok(s)
}

/// A shard already in `--out` from an earlier, interrupted run: reused when
/// it is of this campaign, refused when it is of another.
pub fn existing(path: &Path, want: &Provenance, seeds: &[u64]) -> Result<Option<String>> {
    if !path.exists() {
        return Ok(None);
    }
    let f = read_campaign(path)?;
    if &f.provenance != want || f.seeds != seeds {
        return Err(Usage(format!(
            "{}: a shard of another campaign (scenario hash {}, seeds {}); remove it or choose another --out",
            path.display(),
            f.provenance.scenario_hash,
            ranges(&f.seeds)
        ))
        .into());
    }
    Ok(Some(std::fs::read_to_string(path).with_context(|| {
        format!("cannot read {}", path.display())
    })?))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn env(vars: &'static [(&'static str, &'static str)]) -> impl Fn(&str) -> Option<String> {
        move |k| {
            vars.iter()
                .find(|(n, _)| *n == k)
                .map(|(_, v)| v.to_string())
        }
    }

    #[test]
    fn the_split_covers_every_item_once_in_order() {
        for len in [0u64, 1, 5, 7, 1000] {
            for n in [1u64, 2, 3, 4, 7, 13, 2000] {
                let mut all = Vec::new();
                let mut sizes = Vec::new();
                for i in 0..n {
                    let r = split(10..10 + len, i, n);
                    sizes.push(r.end - r.start);
                    all.extend(r);
                }
                assert_eq!(all, (10..10 + len).collect::<Vec<_>>(), "len {len}, n {n}");
                let (lo, hi) = (sizes.iter().min().unwrap(), sizes.iter().max().unwrap());
                assert!(hi - lo <= 1, "len {len}, n {n}: sizes {lo}..{hi}");
            }
        }
    }

    #[test]
    fn slurm_indices_count_from_the_arrays_minimum() {
        let e = env(&[
            ("SLURM_ARRAY_TASK_ID", "3"),
            ("SLURM_ARRAY_TASK_MIN", "1"),
            ("SLURM_ARRAY_TASK_COUNT", "4"),
        ]);
        let s = resolve(&ShardSpec::Auto { count: None }, &e).unwrap();
        assert_eq!((s.index, s.count, s.from.as_str()), (2, 4, "slurm"));
        let stepped = env(&[
            ("SLURM_ARRAY_TASK_ID", "20"),
            ("SLURM_ARRAY_TASK_MIN", "0"),
            ("SLURM_ARRAY_TASK_STEP", "10"),
            ("SLURM_ARRAY_TASK_COUNT", "4"),
        ]);
        assert_eq!(
            resolve(&ShardSpec::Auto { count: None }, &stepped)
                .unwrap()
                .index,
            2
        );
        let k8s = env(&[("JOB_COMPLETION_INDEX", "5")]);
        assert!(resolve(&ShardSpec::Auto { count: None }, &k8s).is_err());
        let s = resolve(&ShardSpec::Auto { count: Some(8) }, &k8s).unwrap();
        assert_eq!((s.index, s.count, s.from.as_str()), (5, 8, "kubernetes"));
        let aws = env(&[("AWS_BATCH_JOB_ARRAY_INDEX", "8")]);
        assert!(resolve(&ShardSpec::Auto { count: Some(8) }, &aws).is_err());
        assert!(resolve(&ShardSpec::Auto { count: None }, &env(&[])).is_err());
    }

    #[test]
    fn bad_specs_are_refused() {
        for s in ["3/3", "1/0", "x/2", "2", "auto/0", "-1/4"] {
            assert!(parse_spec(s).is_err(), "{s}");
        }
        assert_eq!(
            parse_spec("0/1"),
            Ok(ShardSpec::Index { index: 0, count: 1 })
        );
    }

    #[test]
    fn ranges_are_compact() {
        assert_eq!(ranges(&[1, 2, 3, 7, 9, 10]), "1..4, 7..8, 9..11");
        assert_eq!(ranges(&[]), "");
    }
}
