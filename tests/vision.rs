//! `runtime depth`: the files it writes read back as the formats define
//! them and hold eq. 12; bad flags are named, with exit 2.

use std::path::{Path, PathBuf};
use std::process::Command;
mod common;

fn runtime() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_runtime"))
}

fn dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("hoverguard-depth-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// `runtime <cmd> <args>`, run to its end.
fn tool(cmd: &str, args: &[&str]) -> std::process::Output {
    Command::new(runtime())
        .arg(cmd)
        .args(args)
        .output()
        .unwrap()
}

fn depth(args: &[&str]) -> std::process::Output {
    tool("depth", args)
}

/// Reads a one-channel PFM into rows top to bottom.
fn read_pfm(bytes: &[u8]) -> (usize, usize, Vec<f32>) {
    // three text lines: "Pf", "W H", scale
    let mut lines = 0;
    let mut at = 0;
    while lines < 3 {
        if bytes[at] == b'\n' {
            lines += 1;
        }
        at += 1;
    }
    let head = std::str::from_utf8(&bytes[..at]).unwrap();
    let mut it = head.split_whitespace();
    assert_eq!(it.next(), Some("Pf"));
    let w: usize = it.next().unwrap().parse().unwrap();
    let h: usize = it.next().unwrap().parse().unwrap();
    let scale: f64 = it.next().unwrap().parse().unwrap();
    assert!(scale < 0.0, "little-endian is a negative scale");
    let data = &bytes[at..];
    assert_eq!(data.len(), w * h * 4);
    let mut px = vec![0f32; w * h];
    // rows are stored bottom to top
    for (r, row) in data.chunks_exact(w * 4).enumerate() {
        let y = h - 1 - r;
        for (x, b) in row.chunks_exact(4).enumerate() {
            px[y * w + x] = f32::from_le_bytes([b[0], b[1], b[2], b[3]]);
        }
    }
    (w, h, px)
}

/// z-depth of pixel (u, v) of a level camera `h` up, `angle` to the horizon,
/// written independently of the crate: the ray's world direction met with
/// the ground plane.
fn expected(h: f64, angle_deg: f64, (fx, fy, cx, cy): (f64, f64, f64, f64), u: f64, v: f64) -> f64 {
    let a = angle_deg.to_radians();
    let (x, y) = ((u - cx) / fx, (v - cy) / fy);
    // world (forward, left, up) of camera right, down, axis
    let right = [0.0, -1.0, 0.0];
    let down = [a.sin(), 0.0, -a.cos()];
    let axis = [a.cos(), 0.0, a.sin()];
    let dz = x * right[2] + y * down[2] + axis[2];
    assert!(dz < 0.0);
    // the ray's parameter at the ground; l's axis component is 1
    h / -dz
}

#[test]
fn a_pfm_holds_eq12_bottom_row_first() {
    let d = dir("pfm");
    let out = d.join("d.pfm");
    let o = depth(&["--height", "1.5", "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let (w, h, px) = read_pfm(&std::fs::read(&out).unwrap());
    assert_eq!((w, h), (640, 480));
    let k = (525.0, 525.0, 319.5, 239.5);
    for (u, v) in [
        (0, 0),
        (639, 0),
        (320, 240),
        (0, 479),
        (639, 479),
        (100, 400),
    ] {
        let want = expected(1.5, -83.0, k, u as f64, v as f64);
        let got = px[v * w + u] as f64;
        assert!(
            (got - want).abs() <= 1e-6 * want,
            "({u}, {v}): {got} vs {want}"
        );
    }
    // the top of the image looks further: depth grows upwards in the image
    assert!(px[0] > px[479 * w]);
}

#[test]
fn a_png_is_16_bit_at_5000_per_metre_and_0_above_the_horizon() {
    let d = dir("png");
    let out = d.join("d.png");
    let o = depth(&[
        "--height",
        "0.8",
        "--angle",
        "-20",
        "--width",
        "64",
        "--height-px",
        "48",
        "--fx",
        "50",
        "--fy",
        "50",
        "--cx",
        "31.5",
        "--cy",
        "23.5",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let dec = png::Decoder::new(std::fs::File::open(&out).unwrap());
    let mut r = dec.read_info().unwrap();
    let mut buf = vec![0; r.output_buffer_size()];
    let info = r.next_frame(&mut buf).unwrap();
    assert_eq!((info.width, info.height), (64, 48));
    assert_eq!(info.bit_depth, png::BitDepth::Sixteen);
    assert_eq!(info.color_type, png::ColorType::Grayscale);
    let k = (50.0, 50.0, 31.5, 23.5);
    let (mut zero, mut valid) = (0, 0);
    for v in 0..48 {
        for u in 0..64 {
            let i = 2 * (v * 64 + u);
            let got = u16::from_be_bytes([buf[i], buf[i + 1]]);
            // 20° below the horizon with a ±25° view: the top rows see sky
            let a = (-20f64).to_radians();
            let dz = ((v as f64 - 23.5) / 50.0) * -a.cos() + a.sin();
            if dz >= 0.0 {
                assert_eq!(got, 0, "({u}, {v}) looks above the horizon");
                zero += 1;
                continue;
            }
            let want = expected(0.8, -20.0, k, u as f64, v as f64) * 5000.0;
            if want >= 65535.5 {
                assert_eq!(got, 0, "beyond u16's 13.1 m");
                zero += 1;
            } else {
                assert_eq!(got, want.round() as u16, "({u}, {v})");
                valid += 1;
            }
        }
    }
    assert!(zero > 0 && valid > 0);
}

#[test]
fn bad_flags_are_named_with_exit_2() {
    let d = dir("bad");
    let out = d.join("d.pfm");
    let o = out.to_str().unwrap();
    for (args, names) in [
        (vec!["--height", "-1", "--out", o], "--height"),
        (vec!["--height", "NaN", "--out", o], "--height"),
        (
            vec!["--height", "1", "--angle", "120", "--out", o],
            "--angle",
        ),
        (vec!["--height", "1", "--fx", "0", "--out", o], "--fx"),
        (vec!["--height", "1", "--width", "0", "--out", o], "--width"),
        (
            vec!["--height", "1", "--width", "4000", "--out", o],
            "--width",
        ),
        (vec!["--height", "1", "--out", "/tmp/x.jpg"], "--out"),
    ] {
        let r = depth(&args);
        let err = String::from_utf8_lossy(&r.stderr);
        assert_eq!(r.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(names), "{args:?}: {err}");
    }
    assert!(!out.exists(), "nothing written on bad input");
}

/// A TUM file of a camera climbing and swaying, optionally shifted up by
/// `dz` and late by `dt`.
fn tum_file(path: &std::path::Path, dz: f64, dt: f64) {
    let mut s = String::from("# timestamp tx ty tz qx qy qz qw\n");
    for i in 0..90 {
        let t = i as f64 / 15.0;
        let (x, y, z) = (0.2 * t.sin(), 0.05 * t, 1.0 + 0.3 * t + dz);
        // a camera pitched down, turning slowly about z
        let (h, p) = (0.1 * t / 2.0, -0.7f64);
        let (qw, qx, qy, qz) = (
            h.cos() * p.cos(),
            -h.sin() * p.sin(),
            h.cos() * p.sin(),
            h.sin() * p.cos(),
        );
        s.push_str(&format!(
            "{:.6} {x:.9} {y:.9} {z:.9} {qx:.9} {qy:.9} {qz:.9} {qw:.9}\n",
            t + dt
        ));
    }
    std::fs::write(path, s).unwrap();
}

fn trajectory(args: &[&str]) -> std::process::Output {
    tool("trajectory", args)
}

#[test]
fn trajectory_errors_are_evo_s_and_bad_files_are_named() {
    let d = dir("traj");
    let (r, e) = (d.join("ref.txt"), d.join("est.txt"));
    tum_file(&r, 0.0, 0.0);
    tum_file(&e, 0.02, 0.004);
    let out = d.join("eval.json");
    let run = |align: &str| {
        let o = trajectory(&[
            "--reference",
            r.to_str().unwrap(),
            "--estimate",
            e.to_str().unwrap(),
            "--align",
            align,
            "--json",
            "--out",
            out.to_str().unwrap(),
        ]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        let file: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
        assert_eq!(v, file, "--out holds what --json prints");
        v
    };
    // unaligned: every position is 2 cm off; the relative motions are not
    let v = run("none");
    assert_eq!(v["ate_m"]["pairs"], 90);
    let rmse = v["ate_m"]["stats"]["rmse"].as_f64().unwrap();
    assert!((rmse - 0.02).abs() < 1e-6, "{rmse}");
    assert!(v["rpe_m"]["stats"]["max"].as_f64().unwrap() < 1e-6);
    // aligned, the shift is taken out
    let v = run("se3");
    assert!(v["ate_m"]["stats"]["rmse"].as_f64().unwrap() < 1e-6);
    // bad input: the file, its line and the field, exit 2
    std::fs::write(&e, "# c\n0.0 0 0 1 0 0 0 1\n0.1 0 zero 1 0 0 0 1\n").unwrap();
    let o = trajectory(&[
        "--reference",
        r.to_str().unwrap(),
        "--estimate",
        e.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        err.contains("--estimate") && err.contains("line 3") && err.contains("`ty`"),
        "{err}"
    );
    let o = trajectory(&[
        "--reference",
        "/nonexistent.txt",
        "--estimate",
        e.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--reference /nonexistent.txt"));
}

/// hoverguard's own TUM files hold heights alone: an alignment of them is
/// refused with evo's words, exit 2; unaligned, the ATE and the RPE are
/// given as before.
#[test]
fn a_height_only_trajectory_refuses_alignment_with_evo_s_message() {
    let d = dir("height-only");
    let out = d.join("sim");
    let o = tool(
        "sim",
        &[
            "--scenario",
            "bebop-hover",
            "--controller",
            "ftc1",
            "--out",
            out.to_str().unwrap(),
        ],
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let (r, e) = (out.join("groundtruth.tum"), out.join("vision.tum"));
    let files = [
        "--reference",
        r.to_str().unwrap(),
        "--estimate",
        e.to_str().unwrap(),
    ];
    for align in ["se3", "sim3"] {
        let o = trajectory(&[&files[..], &["--align", align]].concat());
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{align}: {err}");
        assert!(
            err.contains(&format!("--align {align}"))
                && err.contains("Degenerate covariance rank, Umeyama alignment is not possible")
                && err.contains("rank 1"),
            "{err}"
        );
    }
    let o = trajectory(&[&files[..], &["--align", "none", "--json"]].concat());
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let (ate, rpe) = (&v["ate_m"]["stats"], &v["rpe_m"]["stats"]);
    assert!(
        ate["rmse"].as_f64().unwrap() > 0.0 && ate["rmse"].as_f64().unwrap() < 0.01,
        "{v}"
    );
    assert!(rpe["count"].as_u64().unwrap() > 100, "{v}");
}

/// The columns of a trace.csv by name.
fn trace_columns(text: &str) -> (Vec<String>, Vec<Vec<String>>) {
    let mut lines = text.lines();
    let head = lines.next().unwrap().split(',').map(String::from).collect();
    let rows = lines
        .map(|l| l.split(',').map(String::from).collect())
        .collect();
    (head, rows)
}

/// The valid rows of `depth.csv`'s `rows`: as many images as `n`, more
/// than `min_valid` of them valid.
fn valid_depth(
    rows: &[Vec<String>],
    n: std::ops::RangeInclusive<usize>,
    min_valid: usize,
) -> Vec<&Vec<String>> {
    assert!(n.contains(&rows.len()), "{} depth images", rows.len());
    let valid: Vec<&Vec<String>> = rows.iter().filter(|r| r[3] == "1").collect();
    assert!(
        valid.len() > min_valid,
        "{} valid depth images",
        valid.len()
    );
    valid
}

/// `runtime launch` or `runtime sim` of bebop-hover with FTC1 for `secs`
/// seconds in `d`, with `sets`: its trace and its stdout.
fn fly_ftc1(d: &Path, cmd: &str, out: &str, secs: u32, sets: &[String]) -> (String, String) {
    let secs = secs.to_string();
    let duration = format!("duration_s={secs}");
    let mut c = Command::new(runtime());
    c.current_dir(d)
        .args([
            cmd,
            "--scenario",
            "bebop-hover",
            "--controller",
            "ftc1",
            "--out",
            out,
        ])
        .args(if cmd == "launch" {
            ["--duration", secs.as_str()]
        } else {
            ["--set", duration.as_str()]
        })
        .args(sets);
    let o = common::ran(&mut c, cmd);
    (
        std::fs::read_to_string(d.join(out).join("trace.csv")).unwrap(),
        String::from_utf8_lossy(&o.stdout).to_string(),
    )
}

/// The capture time [s] of a trace row's pose, whose y_v must be the
/// trajectory `z` there, within 1e-9 m.
fn capture_on(r: &[String], cap: usize, y_v: usize, z: &dyn Fn(f64) -> f64) -> f64 {
    let t = r[cap].parse::<f64>().unwrap() * 0.01;
    let y: f64 = r[y_v].parse().unwrap();
    assert!(
        (y - z(t)).abs() < 1e-9,
        "at {} s: y_v {y}, the trajectory at its capture ({t} s) {}",
        r[0],
        z(t)
    );
    t
}

#[test]
fn a_replayed_orb_slam_trajectory_gives_its_altitude_as_five_processes_and_in_lockstep() {
    use hoverguard_services::vision::camera::{CameraConfig, CameraPose};
    use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
    let d = dir("replay");
    // a known trajectory, from 1 s on: the SLAM initialised at 1 s
    let z = |t: f64| 0.9 + 0.15 * (0.8 * t).sin();
    let cam = CameraConfig::default();
    let c0 = CameraPose::of_vehicle(&cam, Vector3::new(0.0, 0.0, z(1.0)));
    let mut text = String::from("# timestamp tx ty tz qx qy qz qw\n");
    for k in 100..=600 {
        let t = k as f64 * 0.01;
        // camera i in camera 0's frame (ORB-SLAM's convention): level, so
        // the same axes, moved by R_wc0ᵀ·(c_i − c_0)
        let ci = CameraPose::of_vehicle(&cam, Vector3::new(0.0, 0.0, z(t)));
        let p = Isometry3::from_parts(
            Translation3::from(c0.r_wc.transpose() * (ci.centre - c0.centre)),
            UnitQuaternion::identity(),
        );
        let tr = p.translation.vector;
        text.push_str(&format!(
            "{t:.6} {:.12} {:.12} {:.12} 0 0 0 1\n",
            tr.x, tr.y, tr.z
        ));
    }
    let file = d.join("CameraTrajectory.txt");
    std::fs::write(&file, text).unwrap();
    let sets = [
        "--set".to_string(),
        "slam.source=replay".to_string(),
        "--set".to_string(),
        format!("slam.replay_file={}", file.display()),
        "--set".to_string(),
        format!("slam.replay_height_m={}", z(1.0)),
    ];
    let run = |cmd: &str, out: &str| fly_ftc1(&d, cmd, out, 6, &sets).0;
    let launched = run("launch", "run");
    let (head, rows) = trace_columns(&launched);
    let col = |name: &str| head.iter().position(|h| h == name).unwrap();
    let (y_v, cap, trk) = (col("y_v"), col("capture_tick"), col("tracking"));
    let mut ok = 0;
    for r in &rows {
        match r[trk].as_str() {
            "1" => {
                ok += 1;
                let t = capture_on(r, cap, y_v, &z);
                assert!(t >= 1.0 - 1e-9);
            }
            // before the first pose: no map yet, the flight on the altimeter
            "2" => assert!(r[0].parse::<f64>().unwrap() < 1.2, "{r:?}"),
            other => panic!("tracking {other} at {r:?}"),
        }
    }
    assert!(ok > 400, "{ok} rows on the replay");
    // the lockstep run flies the same trace
    assert_eq!(launched, run("sim", "sim"));
}

/// A SLAM beside the flight: it resends its pose lines (`lines`) until
/// stopped, as a file sent early, every 50–150 ms (seeded), in datagrams of
/// 16 lines, each round after a garbage datagram.
struct Sender {
    done: std::sync::Arc<std::sync::atomic::AtomicBool>,
    thread: std::thread::JoinHandle<()>,
}

impl Sender {
    fn start(port: u16, lines: String, seed: u64) -> Self {
        let done = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let stop = done.clone();
        let thread = std::thread::spawn(move || {
            let tx = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
            let to = ("127.0.0.1", port);
            let mut rng = hoverguard_services::rng::XorShift64(0x9e37_79b9 ^ seed);
            while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                let _ = tx.send_to(b"not a pose\n", to);
                for chunk in lines.lines().collect::<Vec<_>>().chunks(16) {
                    let _ = tx.send_to(chunk.join("\n").as_bytes(), to);
                }
                let ms = 50 + rng.next_u64() % 101;
                std::thread::sleep(std::time::Duration::from_millis(ms));
            }
        });
        Self { done, thread }
    }

    fn stop(self) {
        self.done.store(true, std::sync::atomic::Ordering::Relaxed);
        self.thread.join().unwrap();
    }
}

/// `runtime replay DIR --json` (with `extra`): its report, after checking
/// that it says identical (exit 0), or with `--ignore-record` that it
/// diverged (exit 1).
fn replayed(dir: &Path, extra: &[&str]) -> serde_json::Value {
    let (code, r) = common::replay(&runtime(), dir, extra);
    let alone = extra.contains(&"--ignore-record");
    assert_eq!(code, Some(if alone { 1 } else { 0 }), "{r}");
    assert_eq!(r["identical"], !alone, "{r}");
    r
}

/// The `external` source listening on 127.0.0.1:`port`, its map's height
/// `height_m`, as `--set`s.
fn external_sets(port: u16, height_m: f64) -> Vec<String> {
    [
        "slam.source=external".to_string(),
        format!("slam.external_listen=127.0.0.1:{port}"),
        format!("slam.replay_height_m={height_m}"),
    ]
    .into_iter()
    .flat_map(|kv| ["--set".to_string(), kv])
    .collect()
}

/// The external source under `hold`, its SLAM resending with jitter: the
/// flight replayed from its record (the datagrams as taken, and the holds)
/// is identical; the lockstep run alone is not.
#[test]
fn a_held_external_flight_fed_with_jitter_replays_identical_from_its_record() {
    let d = dir("external-held");
    let port = free_port();
    let mut lines = String::new();
    for k in (100..=400).step_by(7) {
        let t = k as f64 * 0.01;
        lines.push_str(&format!("{t:.6} 0 0 {:.6} 0 0 0 1 ok\n", 0.05 * (t - 1.0)));
    }
    let sender = Sender::start(port, lines, 2);
    let mut sets = external_sets(port, 1.0);
    sets.extend(["--set".to_string(), "timing.on_timeout=hold".to_string()]);
    fly_ftc1(&d, "launch", "run", 4, &sets);
    sender.stop();
    let r = replayed(&d.join("run"), &[]);
    assert!(r["datagrams"].as_u64().unwrap() > 20, "{r}");
    replayed(&d.join("run"), &["--ignore-record"]);
}

/// A free loopback UDP port.
fn free_port() -> u16 {
    std::net::UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

#[test]
fn an_external_slam_s_pose_lines_over_udp_give_its_altitude_in_a_launched_flight() {
    use hoverguard_services::vision::camera::{CameraConfig, CameraPose};
    use nalgebra::Vector3;
    let d = dir("external");
    // lockstep has no outside: refused with the field named
    let o = Command::new(runtime())
        .args([
            "sim",
            "--scenario",
            "bebop-hover",
            "--set",
            "slam.source=external",
        ])
        .args(["--set", "slam.replay_height_m=1"])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("slam.source") && err.contains("runtime launch"),
        "{err}"
    );
    // a free loopback port for the flight to listen on
    let port = free_port();
    // a known trajectory from 1 s to 5 s, about 14 Hz, lost from 3.0 to 3.3 s
    let z = |t: f64| 0.9 + 0.15 * (0.8 * t).sin();
    let cam = CameraConfig::default();
    let c0 = CameraPose::of_vehicle(&cam, Vector3::new(0.0, 0.0, z(1.0)));
    let mut lines = String::from("# timestamp tx ty tz qx qy qz qw state\n");
    for k in (100..=500).step_by(7) {
        let t = k as f64 * 0.01;
        let ci = CameraPose::of_vehicle(&cam, Vector3::new(0.0, 0.0, z(t)));
        let tr = c0.r_wc.transpose() * (ci.centre - c0.centre);
        let state = if (300..=330).contains(&k) {
            "lost"
        } else {
            "ok"
        };
        lines.push_str(&format!(
            "{t:.6} {:.12} {:.12} {:.12} 0 0 0 1 {state}\n",
            tr.x, tr.y, tr.z
        ));
    }
    let sender = Sender::start(port, lines.clone(), 1);
    let mut sets = external_sets(port, z(1.0));
    // the frames and depth a real SLAM would take, through shared memory
    sets.extend(["--set".to_string(), "slam.external_frames=true".to_string()]);
    let (launched, _) = fly_ftc1(&d, "launch", "run", 6, &sets);
    sender.stop();
    // the lockstep run fed the datagrams the flight took flies its trace,
    // byte for byte; replayed from its record, identical; without, not
    let mut fed = sets.clone();
    fed.extend(["--inputs".to_string(), d.join("run").display().to_string()]);
    assert_eq!(fly_ftc1(&d, "sim", "sim", 6, &fed).0, launched);
    let r = replayed(&d.join("run"), &[]);
    assert!(r["datagrams"].as_u64().unwrap() > 20, "{r}");
    let (head, rows) = trace_columns(&launched);
    let col = |name: &str| head.iter().position(|h| h == name).unwrap();
    let (y_v, cap, trk) = (col("y_v"), col("capture_tick"), col("tracking"));
    let (mut ok, mut lost, mut timed_out) = (0, 0, 0);
    for r in &rows {
        let now: f64 = r[0].parse().unwrap();
        match r[trk].as_str() {
            "1" => {
                ok += 1;
                let t = capture_on(r, cap, y_v, &z);
                // the newest pose at or before the tick, never a later one;
                // after the last (4.99 s), held until the timeout
                let newest = 4.99f64.min(now);
                assert!(t <= now + 1e-9, "at {now} s: pose of {t} s");
                assert!(newest - t < 0.07 + 1e-9, "at {now} s: pose of {t} s");
                assert!(
                    now - t <= 0.5 + 1e-9,
                    "at {now} s: pose of {t} s, timed out"
                );
            }
            "0" if (3.0..3.4).contains(&now) => lost += 1,
            "0" if now > 4.99 + 0.5 => timed_out += 1,
            "2" => assert!(now < 1.0 + 1e-9, "uninitialised at {now} s"),
            other => panic!("tracking {other} at {r:?}"),
        }
    }
    assert!(ok > 300, "{ok} rows on the external poses");
    // one depth image per frame, eq. 12 bit for bit once a height is judged
    let depth = std::fs::read_to_string(d.join("run").join("depth.csv")).unwrap();
    let (_, drows) = trace_columns(&depth);
    // the vehicle flies the fake trajectory: its height is judged steady late
    let valid = valid_depth(&drows, 85..=91, 10);
    assert!(valid.iter().all(|r| r[5] == "307200" && r[6] == "307200"));
    assert!(lost >= 25, "{lost} rows lost where the SLAM said so");
    assert!(
        timed_out >= 40,
        "{timed_out} rows lost after the poses stopped"
    );
}

#[test]
fn tracked_from_pixels_as_six_processes_flies_the_lockstep_trace_and_reads_frames_in_place() {
    let d = dir("tracked");
    let sets = ["--set".to_string(), "slam.source=tracked".to_string()];
    let run = |cmd: &str, out: &str| fly_ftc1(&d, cmd, out, 5, &sets);
    let (launched, report) = run("launch", "run");
    // the camera is a process of its own, and its frames reach the tracker
    // through shared memory, one per release (75 in 5 s at 15 Hz)
    let frames = report
        .lines()
        .find(|l| l.starts_with("bulk/frame → slam_bridge.slam") && l.contains("age at use"))
        .unwrap_or_else(|| panic!("no frame stream in the report:\n{report}"));
    let toks: Vec<&str> = frames.split_whitespace().collect();
    let at = toks.iter().position(|t| *t == "use").unwrap();
    // p50, p99, p99.9, max, then the count of samples used
    let n: u64 = toks[at + 5].parse().unwrap();
    assert!((70..=75).contains(&n), "{n} frames used: {frames}");
    assert!(frames.contains("late 0 held 0"), "{frames}");
    let (head, rows) = trace_columns(&launched);
    let trk = head.iter().position(|h| h == "tracking").unwrap();
    assert!(
        rows.iter().filter(|r| r[trk] == "1").count() > 200,
        "tracked from pixels for most of the flight"
    );
    // the depth stream, read in place by the launcher as an outside RGB-D
    // consumer would: one image per frame, eq. 12 bit for bit at one judged
    // height; the tracker's map starts on the first one's frame, and its
    // first pose is of the next frame
    let cap = head.iter().position(|h| h == "capture_tick").unwrap();
    let y_v = head.iter().position(|h| h == "y_v").unwrap();
    let first = rows.iter().find(|r| r[trk] == "1").unwrap();
    let depth = std::fs::read_to_string(d.join("run").join("depth.csv")).unwrap();
    let (dh, drows) = trace_columns(&depth);
    assert_eq!(
        dh,
        [
            "tick",
            "capture_tick",
            "frame",
            "valid",
            "height_m",
            "pixels",
            "eq12_equal"
        ]
    );
    let valid = valid_depth(&drows, 70..=76, 20);
    let at = drows.iter().position(|r| r[3] == "1").unwrap();
    assert_eq!(
        drows[at + 1][1],
        first[cap],
        "the first pose is of the frame after the first depth's"
    );
    let h0: f64 = valid[0][4].parse().unwrap();
    let y0: f64 = first[y_v].parse().unwrap();
    assert!((y0 - h0).abs() < 0.01, "first pose {y0}, map at {h0}");
    for r in &valid {
        assert_eq!(r[4], valid[0][4], "depth at the judged height: {r:?}");
        assert_eq!(
            (r[5].as_str(), r[6].as_str()),
            ("307200", "307200"),
            "{r:?}"
        );
    }
    no_page_faults_once_flying(&d.join("run"));
    assert_eq!(launched, run("sim", "sim").0);
}

/// Every loop of a process that locked its memory faults (next to) no page
/// in from its first release on: its heap and its segments were mapped and
/// locked before the epoch. Where the lock was refused (a small RLIMIT_MEMLOCK)
/// there is nothing to hold it to, and the refusal must be the reason.
fn no_page_faults_once_flying(run: &Path) {
    let text = std::fs::read_to_string(run.join("summary.json")).unwrap();
    let s: serde_json::Value = serde_json::from_str(&text).unwrap();
    let services = s["timing"].as_array().expect("timing per service");
    assert!(services.len() >= 6, "{services:?}");
    for t in services {
        let loops = t["loops"].as_array().expect("loops");
        assert!(!loops.is_empty(), "{t}");
        if t["mlockall"] != true {
            assert!(
                !hoverguard_runtime::rt::MemlockLimit::current().covers(1 << 30),
                "{} ran unlocked under a memlock limit that covers it",
                t["service"]
            );
            continue;
        }
        // 0 in 29 of 30 traced 30 s launches, 1 in one (docs/results/tracked-timing.md);
        // 1 570 in the tracker before its heap was grown and locked
        for l in loops {
            let n = l["page_faults"].as_u64().unwrap();
            assert!(n <= 2, "{}.{}: {n} page faults", t["service"], l["name"]);
        }
    }
}

/// A 16-bit gray PNG's samples.
fn read_png16(path: &std::path::Path) -> Vec<u16> {
    let mut r = png::Decoder::new(std::fs::File::open(path).unwrap())
        .read_info()
        .unwrap();
    let mut buf = vec![0; r.output_buffer_size()];
    let info = r.next_frame(&mut buf).unwrap();
    assert_eq!(
        (info.bit_depth, info.color_type),
        (png::BitDepth::Sixteen, png::ColorType::Grayscale)
    );
    buf.chunks_exact(2)
        .map(|b| u16::from_be_bytes([b[0], b[1]]))
        .collect()
}

#[test]
fn a_dumped_tum_rgbd_folder_reads_back_as_eq12_and_the_trace() {
    use hoverguard_services::vision::{
        camera::{CameraConfig, CameraPose},
        depth,
    };
    use nalgebra::Vector3;
    let d = dir("dump");
    let common = [
        "--scenario",
        "bebop-hover",
        "--controller",
        "ftc1",
        "--seed",
        "3",
    ];
    let dump = |height: &str, out: &str| {
        let o = Command::new(runtime())
            .arg("dump-rgbd")
            .args(common)
            .args(["--set", "duration_s=4", "--depth-height", height, "--out"])
            .arg(d.join(out))
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    };
    dump("truth", "truth");
    let sim = Command::new(runtime())
        .arg("sim")
        .args(common)
        .args(["--set", "duration_s=4", "--out"])
        .arg(d.join("sim"))
        .output()
        .unwrap();
    assert!(sim.status.success());
    // the trace's z by tick
    let (head, rows) = trace_columns(&std::fs::read_to_string(d.join("sim/trace.csv")).unwrap());
    let zc = head.iter().position(|h| h == "z").unwrap();
    let z: Vec<f64> = rows.iter().map(|r| r[zc].parse().unwrap()).collect();
    let cam = CameraConfig::default();
    // groundtruth: the camera above the trace's z at every tick
    let gt = std::fs::read_to_string(d.join("truth/groundtruth.txt")).unwrap();
    let gt: Vec<Vec<f64>> = gt
        .lines()
        .filter(|l| !l.starts_with('#'))
        .map(|l| l.split_whitespace().map(|x| x.parse().unwrap()).collect())
        .collect();
    assert_eq!(gt.len(), z.len());
    for (k, g) in gt.iter().enumerate() {
        assert!((g[0] - k as f64 * 0.01).abs() < 1e-6);
        assert!(
            (g[3] - cam.mount_m[2] - z[k]).abs() < 1e-8,
            "tick {k}: {} against {}",
            g[3],
            z[k]
        );
    }
    // each depth PNG is eq. 12 at the truth of its capture, at 5000 = 1 m
    let assoc = std::fs::read_to_string(d.join("truth/associations.txt")).unwrap();
    let pairs: Vec<Vec<&str>> = assoc
        .lines()
        .map(|l| l.split_whitespace().collect())
        .collect();
    assert!(pairs.len() > 35, "{} frames", pairs.len());
    let mut want = vec![0u16; (cam.width * cam.height) as usize];
    for p in pairs.iter().step_by(9) {
        assert!(d.join("truth").join(p[1]).exists());
        let k = (p[2].parse::<f64>().unwrap() / 0.01).round() as usize;
        let pose = CameraPose::of_vehicle(&cam, Vector3::new(0.0, 0.0, z[k]));
        depth::fill_u16(&cam, &pose, pose.height(), &mut want);
        assert_eq!(read_png16(&d.join("truth").join(p[3])), want, "{}", p[3]);
    }
    let yaml = std::fs::read_to_string(d.join("truth/orbslam_rgbd.yaml")).unwrap();
    assert!(
        yaml.starts_with("%YAML:1.0")
            && yaml.contains("DepthMapFactor: 5000.0")
            && yaml.contains("Camera.fx: 525.0")
    );
    // at the judged height: no depth until the judgement, then one image throughout
    dump("init", "init");
    let lines = |f: &str| -> Vec<String> {
        std::fs::read_to_string(d.join("init").join(f))
            .unwrap()
            .lines()
            .filter(|l| !l.starts_with('#'))
            .map(String::from)
            .collect()
    };
    let (rgb, dep) = (lines("rgb.txt"), lines("depth.txt"));
    assert!(
        !dep.is_empty() && dep.len() < rgb.len(),
        "{} depth of {} frames",
        dep.len(),
        rgb.len()
    );
    let first = read_png16(
        &d.join("init")
            .join(dep[0].split_whitespace().nth(1).unwrap()),
    );
    let last = read_png16(
        &d.join("init")
            .join(dep[dep.len() - 1].split_whitespace().nth(1).unwrap()),
    );
    assert_eq!(first, last);
    // bad input: a flag named, exit 2
    let o = Command::new(runtime())
        .args(["dump-rgbd", "--depth-height", "sky", "--out"])
        .arg(d.join("x"))
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--depth-height"));
}
