//! Stamps the binary with the commit it was built from: a campaign shard's
//! provenance names it, and `runtime merge` refuses shards of two builds.

use std::process::Command;

fn git(args: &[&str]) -> Option<String> {
    let o = Command::new("git").args(args).output().ok()?;
    o.status
        .success()
        .then(|| String::from_utf8_lossy(&o.stdout).trim().to_string())
        .filter(|s| !s.is_empty())
}

fn main() {
    let commit = git(&["rev-parse", "HEAD"]).unwrap_or_else(|| "unknown".to_string());
    println!("cargo:rustc-env=HOVERGUARD_COMMIT={commit}");
    // rebuild when HEAD moves: HEAD itself, and the branch file it names
    if let Some(dir) = git(&["rev-parse", "--absolute-git-dir"]) {
        println!("cargo:rerun-if-changed={dir}/HEAD");
        // (a path that does not exist would rerun this script at every build)
        let refs = git(&["symbolic-ref", "-q", "HEAD"]).into_iter();
        for f in refs.chain(["packed-refs".to_string()]) {
            let p = std::path::Path::new(&dir).join(f);
            if p.exists() {
                println!("cargo:rerun-if-changed={}", p.display());
            }
        }
    }
    println!("cargo:rerun-if-changed=build.rs");
}
