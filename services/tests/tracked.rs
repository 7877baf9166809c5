//! The `tracked` vision source in lockstep: tracked from rendered pixels,
//! accurate at capture and at use, blind on a textureless ground, and deaf
//! to the altimeter once its map is started (Section 3.3).

use hoverguard_runtime::TickCtx;
use hoverguard_schemas::{
    AltimeterSample, CameraFrame, DepthImage, PlantTruth, VisionPose, TRACKING_OK,
    TRACKING_UNINITIALISED,
};
use hoverguard_services::flight::graph_of;
use hoverguard_services::ftc_control::Law;
use hoverguard_services::node::{Node, RunArgs};
use hoverguard_services::nodes::{CameraNode, DepthNode, TrackedSlamNode};
use hoverguard_services::rng::RngKind;
use hoverguard_services::scenario::Scenario;
use hoverguard_services::sim::{fly, Flight};
use hoverguard_services::vision::tum::{self, StampedPose};

const SEED: u64 = 0;

fn tracked(extra: &[&str]) -> Scenario {
    let mut sets = vec!["slam.source=tracked".to_string()];
    sets.extend(extra.iter().map(|s| s.to_string()));
    Scenario::load("bebop-hover")
        .unwrap()
        .with_sets(&sets)
        .unwrap()
}

fn rms(e: &[f64]) -> f64 {
    (e.iter().map(|x| x * x).sum::<f64>() / e.len().max(1) as f64).sqrt()
}

/// One tracked flight as the test reads it.
struct Tracked {
    /// y_v − z at its capture tick, for each tracked frame.
    capture_err: Vec<f64>,
    first_ok: Option<u64>,
    /// (capture time, y_v) of each tracked frame, and (t, z) of each tick.
    estimate: Vec<StampedPose>,
    reference: Vec<StampedPose>,
    /// Its score and trace, once flown.
    result: Option<hoverguard_services::sim::FlightResult>,
}

fn at(t: f64, z: f64) -> StampedPose {
    StampedPose {
        t,
        pose: nalgebra::Isometry3::translation(0.0, 0.0, z),
    }
}

/// Flies `jobs` with vision from pixels, in one lockstep batch.
fn fly_tracked(s: &Scenario, jobs: &[(Law, u64)]) -> Vec<Tracked> {
    let mut f = Flight::new(&graph_of(s), s, jobs, RngKind::Pcg, true).unwrap();
    let (last, tick_s) = (f.last_tick(), s.tick_s());
    let mut out: Vec<Tracked> = (0..jobs.len())
        .map(|_| Tracked {
            capture_err: Vec::new(),
            first_ok: None,
            estimate: Vec::new(),
            reference: Vec::new(),
            result: None,
        })
        .collect();
    let mut z = vec![vec![f64::NAN; last as usize + 2]; jobs.len()];
    let mut frame = vec![0u64; jobs.len()];
    for k in 0..=last {
        f.run(k, k);
        for (i, t) in out.iter_mut().enumerate() {
            let x = f.sample::<PlantTruth>(i);
            z[i][x.header.tick as usize] = x.z;
            t.reference.push(at(x.header.tick as f64 * tick_s, x.z));
            let p = f.sample::<VisionPose>(i);
            if p.frame != frame[i] {
                frame[i] = p.frame;
                if p.tracking == TRACKING_OK {
                    t.first_ok.get_or_insert(k);
                    t.capture_err.push(p.y_v - z[i][p.capture_tick as usize]);
                    t.estimate.push(at(p.capture_tick as f64 * tick_s, p.y_v));
                }
            }
        }
    }
    for (t, r) in out.iter_mut().zip(f.finish()) {
        t.result = Some(r);
    }
    out
}

/// Vision from pixels over ten seeds, PD and FTC1 each, two batches on two
/// threads: every flight within millimetres at capture and at use (against
/// the emulated source's own error on its seed), the ATE and RPE of its
/// poses against the truth present and finite, and FTC1's mean RMSE below
/// PD's, paired by seed.
#[test]
fn over_ten_seeds_tracked_vision_is_within_millimetres_and_ftc1_beats_pd_paired_by_seed() {
    let s = tracked(&[]);
    let jobs: Vec<(Law, u64)> = (0..10u64)
        .flat_map(|seed| [(Law::Pd, seed), (Law::Ftc1, seed)])
        .collect();
    let (a, b) = jobs.split_at(jobs.len() / 2);
    let flights: Vec<Tracked> = std::thread::scope(|sc| {
        let h = sc.spawn(|| fly_tracked(&s, b));
        let mut v = fly_tracked(&s, a);
        v.extend(h.join().unwrap());
        v
    });
    let emulated = Scenario::load("bebop-hover").unwrap();
    let at_use = |rows: &[hoverguard_services::sim::TraceRow]| {
        rms(&rows
            .iter()
            .filter(|r| r.t >= s.metric.rmse_from_s)
            .map(|r| r.y_v - r.z)
            .collect::<Vec<_>>())
    };
    for (t, &(law, seed)) in flights.iter().zip(&jobs) {
        let ok = t.first_ok.expect("vision initialised");
        // the vehicle starts descending from 1 m: the first map waits for a hover
        assert!(ok > 0, "{law:?} seed {seed}: initialised at tick {ok}");
        let e = rms(&t.capture_err);
        let n = t.capture_err.len();
        assert!(
            e < 3e-3,
            "{law:?} seed {seed}: {e} m at capture over {n} frames"
        );
        assert!(n > 300, "{law:?} seed {seed}: {n} tracked frames");
        let theirs = fly(&emulated, law, seed, RngKind::Pcg, true);
        let result = t.result.as_ref().unwrap();
        let mine = at_use(result.trace.as_ref().unwrap());
        let theirs = at_use(theirs.trace.as_ref().unwrap());
        assert!(
            mine <= theirs + 3e-3,
            "{law:?} seed {seed}: at use {mine} m against emulated {theirs} m"
        );
        let ate = tum::ate(&t.reference, &t.estimate, 0.005, tum::Align::None).unwrap();
        let rpe = tum::rpe(&t.reference, &t.estimate, 0.005, 1);
        for (what, st) in [("ATE", &ate.stats), ("RPE", &rpe.stats)] {
            let st = st
                .as_ref()
                .unwrap_or_else(|| panic!("{law:?} seed {seed}: no {what}"));
            assert!(
                st.count > 300 && st.rmse.is_finite() && st.max.is_finite(),
                "{law:?} seed {seed}: {what} {st:?}"
            );
        }
        // the poses' ATE is the capture error, as evo would read it
        assert!((ate_rmse(&ate) - e).abs() < 1e-9, "{law:?} seed {seed}");
    }
    let paired: Vec<f64> = flights
        .chunks(2)
        .map(|p| p[1].result.as_ref().unwrap().rmse - p[0].result.as_ref().unwrap().rmse)
        .collect();
    let mean = paired.iter().sum::<f64>() / paired.len() as f64;
    assert!(
        mean < 0.0,
        "FTC1 − PD, paired by seed: mean {mean} m over {paired:?}"
    );
    // and on the seed of the one-seed test this one replaced
    let one = paired[SEED as usize];
    assert!(one < 0.0, "seed {SEED}: FTC1 − PD {one} m");
}

fn ate_rmse(a: &tum::Ate) -> f64 {
    a.stats.as_ref().map_or(f64::NAN, |s| s.rmse)
}

#[test]
fn a_textureless_ground_gives_no_height_and_the_flight_stays_on_the_altimeter() {
    let s = tracked(&["slam.texture.kind=flat", "duration_s=6"]);
    let mut f = Flight::new(&graph_of(&s), &s, &[(Law::Ftc1, SEED)], RngKind::Pcg, true).unwrap();
    let mut frames = 0;
    for k in 0..=f.last_tick() {
        f.run(k, k);
        let p = f.sample::<VisionPose>(0);
        assert_eq!(p.tracking, TRACKING_UNINITIALISED, "tick {k}");
        assert_eq!(p.y_v, s.plant.z0, "tick {k}: a height was invented");
        frames = p.frame;
    }
    assert!(frames > 80, "{frames} frames were seen");
    let trace = f.finish().pop().unwrap().trace.unwrap();
    // altimeter hold (mode 4) from start to end
    assert!(trace.iter().all(|r| r.mode == 4));
}

/// Steps the camera, the depth node and the tracked node alone on a
/// recorded flight, at their frame releases: its truth, and an altimeter
/// made from it with `fault(tick)` added to every reading and to dy_r, which
/// only the depth node reads. A depth image is in force from the next
/// release on (it leads by `latency_s`, under a frame period). One pose per
/// release.
fn open_loop(
    s: &Scenario,
    rows: &[hoverguard_services::sim::TraceRow],
    fault: &dyn Fn(u64) -> f64,
) -> Vec<VisionPose> {
    let schedule = graph_of(s).schedule(s);
    let frames = schedule.id("slam").unwrap();
    let args = RunArgs {
        law: Law::Ftc1,
        seed: SEED,
        rng: RngKind::Pcg,
        schedule: schedule.clone(),
        lanes: hoverguard_runtime::lanes::Lanes::Scalar,
    };
    let mut camera = CameraNode::new(s, &args).unwrap();
    let mut node = TrackedSlamNode::new(s, &args).unwrap();
    let mut depth_node = DepthNode::new(s, &args).unwrap();
    let mut frame: Box<CameraFrame> = Box::default();
    let mut depth: Box<DepthImage> = Box::default();
    let mut next_depth: Box<DepthImage> = Box::default();
    let mut out = Vec::new();
    for (k, r) in rows.iter().enumerate() {
        let k = k as u64;
        if !schedule.is_due(frames, k) {
            continue;
        }
        let d = fault(k);
        let truth = PlantTruth {
            z: r.z,
            v: r.v,
            ..Default::default()
        };
        let alt = AltimeterSample {
            y_range: r.z + d,
            shared: [r.y_r + d, r.dy_r + 4.0 * d, r.y_i],
            ..Default::default()
        };
        let ctx = TickCtx::new(k, &[]);
        camera.step(&ctx, (&truth,), (&mut *frame,));
        let mut p = VisionPose::default();
        std::mem::swap(&mut depth, &mut next_depth);
        node.step(&ctx, (&*frame, &*depth), (&mut p,));
        depth_node.step(&ctx, (&*frame, &alt), (&mut *next_depth,));
        out.push(p);
    }
    out
}

#[test]
fn after_initialisation_an_altimeter_fault_cannot_reach_y_v_and_during_it_delays_it() {
    let s = tracked(&["duration_s=12"]);
    let rows = fly(
        &Scenario::load("bebop-hover")
            .unwrap()
            .with_sets(&["duration_s=12".into()])
            .unwrap(),
        Law::Ftc1,
        SEED,
        RngKind::Pcg,
        true,
    )
    .trace
    .unwrap();
    let clean = open_loop(&s, &rows, &|_| 0.0);
    let init = clean
        .iter()
        .position(|p| p.tracking == TRACKING_OK)
        .map(|i| clean[i].capture_tick)
        .expect("initialised on a clean altimeter");
    // a fault from 0.5 s after the first map to the end: the same y_v, bit for bit
    let faulty = open_loop(&s, &rows, &|k| {
        if k > init + 50 {
            0.3 + 0.05 * (k % 7) as f64
        } else {
            0.0
        }
    });
    assert_eq!(clean.len(), faulty.len());
    for (k, (a, b)) in clean.iter().zip(&faulty).enumerate() {
        assert_eq!(
            (a.y_v.to_bits(), a.tracking, a.capture_tick),
            (b.y_v.to_bits(), b.tracking, b.capture_tick),
            "tick {k}"
        );
    }
    assert!(clean.iter().filter(|p| p.tracking == TRACKING_OK).count() > 80);
    // a fault present until 2 s after that: no map until it has ended
    let until = init + 200;
    let late = open_loop(&s, &rows, &|k| if k <= until { 0.2 } else { 0.0 });
    let late_init = late
        .iter()
        .position(|p| p.tracking == TRACKING_OK)
        .map(|i| late[i].capture_tick)
        .expect("initialised once the fault ended");
    assert!(
        late_init > until,
        "initialised at tick {late_init}, the fault ended at {until}"
    );
    assert!(late
        .iter()
        .take_while(|p| p.tracking != TRACKING_OK)
        .all(|p| p.tracking == TRACKING_UNINITIALISED));
}

/// The pose of each tick of a lockstep flight, with the truth at its capture.
fn poses(s: &Scenario) -> Vec<(VisionPose, f64)> {
    let mut f = Flight::new(&graph_of(s), s, &[(Law::Ftc1, SEED)], RngKind::Pcg, false).unwrap();
    let mut z = vec![f64::NAN; f.last_tick() as usize + 2];
    let mut out = Vec::new();
    for k in 0..=f.last_tick() {
        f.run(k, k);
        let x = f.sample::<PlantTruth>(0);
        z[x.header.tick as usize] = x.z;
        let p = f.sample::<VisionPose>(0);
        out.push((p, z[p.capture_tick as usize]));
    }
    out
}

#[test]
fn a_request_to_reinitialise_starts_a_new_map_only_from_a_height_judged_again() {
    // an altimeter ramp of 0.15 m/s from 7 to 8.5 s: r2 sees it all along
    let base = [
        "duration_s=13",
        "faults.1.start=7.0",
        "faults.1.end=8.5",
        "faults.1.rate=0.15",
    ];
    let without = poses(&tracked(&base));
    let mut with_sets = base.to_vec();
    with_sets.push("slam.init.reinit_s=[7.5]");
    let with = poses(&tracked(&with_sets));
    let request = 750;
    // without the request, the map started before the fault tracks through it
    assert!(without[request..1300]
        .iter()
        .all(|(p, _)| p.tracking == TRACKING_OK));
    // with it, the first frame after the request drops the map, and no new
    // one starts while the ramp lasts, nor before the judgement has held 0.5 s
    let dropped = (request..with.len())
        .find(|&k| with[k].0.tracking == TRACKING_UNINITIALISED)
        .expect("the request dropped the map");
    assert!(dropped <= request + 14, "dropped at tick {dropped}");
    let again = (dropped..with.len())
        .find(|&k| with[k].0.tracking == TRACKING_OK)
        .expect("a new map once the altimeter is judged fault-free");
    assert!(
        with[again].0.capture_tick >= 900,
        "the new map's frame was captured at tick {}",
        with[again].0.capture_tick
    );
    // before the request, the two flights are the same
    for k in 0..request {
        assert_eq!(with[k].0, without[k].0, "tick {k}");
    }
    // and the new map is as accurate as the first
    let errs: Vec<f64> = with[again..]
        .iter()
        .filter(|(p, _)| p.tracking == TRACKING_OK)
        .map(|(p, z)| p.y_v - z)
        .collect();
    assert!(errs.len() > 100, "{} poses on the new map", errs.len());
    assert!(rms(&errs) < 3e-3, "{} m on the new map", rms(&errs));
}

#[test]
fn requests_to_reinitialise_are_checked() {
    for (set, want) in [
        ("slam.init.reinit_s=[-1.0]", "reinit_s"),
        ("slam.init.reinit_s=[nan]", "reinit_s"),
    ] {
        let e = Scenario::load("bebop-hover")
            .unwrap()
            .with_sets(&[set.into()])
            .unwrap_err()
            .to_string();
        assert!(e.contains(want), "{set}: {e}");
    }
}

/// (publish tick, capture tick, frame, valid, height, pixels equal to eq. 12)
/// of every depth image of a lockstep flight, and (capture tick, y_v) of the
/// tracker's first pose; `resume_at`: the depth node is replaced there by a
/// fresh one restored from its snapshot.
type DepthRow = (u64, u64, u64, u8, f64, usize);

fn depth_images(s: &Scenario, resume_at: Option<u64>) -> (Vec<DepthRow>, (u64, f64)) {
    use hoverguard_schemas::DepthImage;
    use hoverguard_services::vision::depth;
    let g = graph_of(s);
    let node = g.nodes.iter().position(|n| n.name == "depth").unwrap();
    let lead = g.nodes[node].lead_ticks;
    let cam = &s.slam.camera;
    let mut f = Flight::new(&g, s, &[(Law::Ftc1, SEED)], RngKind::Pcg, false).unwrap();
    let mut scratch = vec![0f32; (cam.width * cam.height) as usize];
    let (mut rows, mut first_ok) = (Vec::new(), None);
    for k in 0..=f.last_tick() {
        if Some(k) == resume_at {
            let bytes = f.snapshots(node).pop().unwrap();
            f.renew_node(&g, s, node, SEED + 1000).unwrap();
            f.restore(node, 0, &bytes).unwrap();
        }
        f.run(k, k);
        let p = f.sample::<VisionPose>(0);
        if p.tracking == TRACKING_OK && first_ok.is_none() {
            first_ok = Some((p.capture_tick, p.y_v));
        }
        let frame = f.with_sample::<CameraFrame, _>(0, |c| (c.capture_tick, c.frame));
        f.with_sample::<DepthImage, _>(0, |d| {
            if d.header.tick != k || k == 0 {
                return;
            }
            // paired with the frame of its capture, published `lead` after it
            assert_eq!(d.capture_tick + lead, k);
            assert_eq!((d.capture_tick, d.frame), frame, "tick {k}");
            let equal = if d.valid != 0 {
                depth::fill_level_f32(cam, d.height_m, &mut scratch);
                scratch
                    .iter()
                    .zip(&d.depth[..scratch.len()])
                    .filter(|(a, b)| a.to_bits() == b.to_bits())
                    .count()
            } else {
                0
            };
            rows.push((k, d.capture_tick, d.frame, d.valid, d.height_m, equal));
        });
    }
    (rows, first_ok.expect("the tracker initialised"))
}

#[test]
fn the_depth_stream_is_eq12_at_the_judged_height_paired_with_each_frame_starts_the_map_and_resumes()
{
    let s = tracked(&["duration_s=8"]);
    let (rows, (first_capture, y_v)) = depth_images(&s, None);
    assert!(rows.len() >= 115, "{} images in 8 s", rows.len());
    let valid: Vec<&DepthRow> = rows.iter().filter(|r| r.3 != 0).collect();
    // no depth before the height is judged; from then on, one height and
    // every pixel eq. 12 of it (NaN above the horizon included)
    let h0 = valid[0].4;
    assert!(valid.iter().all(|r| r.4 == h0), "one height, {h0}");
    assert!(valid.iter().all(|r| r.5 == 640 * 480));
    // the tracker's map starts on the first frame with a depth, which it
    // reads at its next release: its first pose is of the next frame
    let first = rows.iter().position(|r| r.3 != 0).unwrap();
    assert_eq!(
        rows[first + 1].1,
        first_capture,
        "the tracker's first pose is of the frame after the first depth's"
    );
    assert!((y_v - h0).abs() < 0.01, "first pose {y_v}, map at {h0}");
    assert!(rows
        .iter()
        .filter(|r| r.3 == 0)
        .all(|r| r.1 < first_capture));
    assert!(valid.len() > rows.len() / 2);
    // resumed from its snapshot, mid-flight, it publishes the same images
    let (resumed, _) = depth_images(&s, Some(500));
    assert_eq!(resumed, rows);
}

#[test]
fn a_process_fault_may_target_the_camera_only_where_the_graph_has_one() {
    let kill = |source: &str| {
        let mut s = Scenario::load("bebop-hover")
            .unwrap()
            .with_sets(&[format!("slam.source={source}")])
            .unwrap();
        let f: hoverguard_services::faults::Fault =
            toml::from_str("kind = \"kill\"\ntarget = \"camera\"\nat = 2.0\n").unwrap();
        s.faults.push(f);
        s.validate("test").map_err(|e| e.to_string())
    };
    assert!(kill("tracked").is_ok(), "{:?}", kill("tracked"));
    let e = kill("emulated").unwrap_err();
    assert!(e.contains("target") && e.contains("got `camera`"), "{e}");
    assert!(e.contains("slam_bridge"), "{e}");
}

/// A transport fault on `pose` acts on the tracker's poses as they are
/// published, at their tick (after the commit of a staged node), as the
/// process executor's publisher does.
#[test]
fn a_transport_fault_on_the_tracked_pose_acts_where_it_is_published() {
    let s = tracked(&["duration_s=7"]);
    let base = fly(&s, Law::Ftc1, SEED, RngKind::Pcg, true).trace.unwrap();
    let mut dropped_s = s.clone();
    let f: hoverguard_services::faults::Fault = toml::from_str(
        "kind = \"drop\"\ntarget = \"pose\"\nstart = 5.0\nend = 6.0\nprobability = 1.0\n",
    )
    .unwrap();
    dropped_s.faults.push(f);
    dropped_s.validate("test").unwrap();
    let dropped = fly(&dropped_s, Law::Ftc1, SEED, RngKind::Pcg, true)
        .trace
        .unwrap();
    let window = |tr: &[hoverguard_services::sim::TraceRow]| -> Vec<f64> {
        tr.iter()
            .filter(|r| r.t >= 5.05 && r.t <= 6.0)
            .map(|r| r.y_v)
            .collect()
    };
    assert!(
        window(&dropped).windows(2).all(|w| w[0] == w[1]),
        "no new pose"
    );
    assert!(window(&base).windows(2).any(|w| w[0] != w[1]));
    assert_eq!(
        dropped[..495],
        base[..495],
        "nothing changes before the fault"
    );
}

/// The tracked flight with a tracking loss from 4.0 to 4.4 s, recorded.
fn lossy() -> Scenario {
    let mut s = tracked(&["duration_s=7"]);
    let f: hoverguard_services::faults::Fault =
        toml::from_str("kind = \"tracking_loss\"\nstart = 4.0\nend = 4.4\n").unwrap();
    s.faults.push(f);
    s.validate("test").unwrap();
    s
}

/// Flies to tick `k`, then, with `restore`, swaps the vision node for a
/// fresh one built with another seed and restored from its snapshot's
/// bytes (without, the fresh node alone), and flies on.
fn tracked_resumed(
    s: &Scenario,
    k: u64,
    restore: bool,
) -> (Vec<hoverguard_services::sim::TraceRow>, usize) {
    let g = graph_of(s);
    let node = g.nodes.iter().position(|n| n.name == "slam").unwrap();
    let mut f = Flight::new(&g, s, &[(Law::Ftc1, SEED)], RngKind::Pcg, true).unwrap();
    f.run(0, k);
    let bytes = f.snapshots(node).pop().unwrap();
    f.renew_node(&g, s, node, SEED + 1000).unwrap();
    if restore {
        f.restore(node, 0, &bytes).unwrap();
    }
    f.run(k + 1, f.last_tick());
    (f.finish().pop().unwrap().trace.unwrap(), bytes.len())
}

#[test]
fn a_restored_tracker_goes_on_with_its_map_bit_for_bit_tracking_lost_and_relocalised() {
    let s = lossy();
    let want = fly(&s, Law::Ftc1, SEED, RngKind::Pcg, true).trace.unwrap();
    let tracking = |k: usize| want[k].tracking;
    // the flight has each state: no map yet, tracking, lost, tracking again
    let (uninit, before, lost, after) = (20, 300, 425, 600);
    assert_eq!(tracking(uninit), TRACKING_UNINITIALISED);
    assert_eq!(tracking(before), TRACKING_OK);
    assert_eq!(tracking(lost), hoverguard_schemas::TRACKING_LOST);
    assert_eq!(tracking(after), TRACKING_OK);
    for k in [uninit, before, 301, 302, lost, after] {
        let (got, len) = tracked_resumed(&s, k as u64, true);
        assert!(
            got == want,
            "restored at tick {k}: diverges from tick {}",
            got.iter().zip(&want).position(|(a, b)| a != b).unwrap_or(0)
        );
        // with a map, the snapshot holds it and the frames it tracks from:
        // the last one and the keyframe's, or while lost the keyframe's
        // (no map yet: the frame kept for its depth)
        let frames = match k {
            _ if k == lost || k == uninit => 1,
            _ => 2,
        };
        assert!(
            (frames * 640 * 480..(frames + 1) * 640 * 480).contains(&len),
            "{len} bytes at tick {k}"
        );
    }
    // a fresh tracker alone starts a new map: the check above can fail
    let (alone, _) = tracked_resumed(&s, before as u64, false);
    assert!(alone != want, "a fresh tracker without the snapshot");
    assert!(alone[before..before + 20]
        .iter()
        .any(|r| r.tracking == TRACKING_UNINITIALISED));
}

#[test]
fn a_tracker_s_snapshot_cut_short_or_of_another_camera_is_refused_naming_why() {
    let s = tracked(&["duration_s=4"]);
    let g = graph_of(&s);
    let node = g.nodes.iter().position(|n| n.name == "slam").unwrap();
    let mut f = Flight::new(&g, &s, &[(Law::Ftc1, SEED)], RngKind::Pcg, false).unwrap();
    f.run(0, 300);
    let bytes = f.snapshots(node).pop().unwrap();
    let e = f
        .restore(node, 0, &bytes[..bytes.len() - 1000])
        .unwrap_err()
        .to_string();
    assert!(e.contains("ends inside a frame"), "{e}");
    let mut junk = bytes.clone();
    junk.push(0);
    let e = f.restore(node, 0, &junk).unwrap_err().to_string();
    assert!(e.contains("after the tracker's snapshot"), "{e}");
    // a smaller camera's tracker
    let small = tracked(&["duration_s=4", "slam.camera.height=400"]);
    let mut f2 = Flight::new(&g, &small, &[(Law::Ftc1, SEED)], RngKind::Pcg, false).unwrap();
    let e = f2.restore(node, 0, &bytes).unwrap_err().to_string();
    assert!(e.contains("for a camera of 256000"), "{e}");
    // and a whole one is taken, after all of these
    f.restore(node, 0, &bytes).unwrap();
}

/// The streams that `from` reaches in `s`'s flight graph through its nodes,
/// skipping the vehicle's (the plant's physics and the camera, which close
/// the loop through the truth, as any sensor does) and those in `skip`.
fn reached_from(s: &Scenario, from: &str, skip: &[&str]) -> Vec<&'static str> {
    let g = graph_of(s);
    let mut reached: Vec<&'static str> = g
        .nodes
        .iter()
        .flat_map(|n| n.outputs())
        .filter(|x| *x == from)
        .collect();
    loop {
        let before = reached.len();
        for n in g
            .nodes
            .iter()
            .filter(|n| !n.vehicle && !skip.contains(&n.name))
        {
            if n.inputs().iter().any(|i| reached.contains(i)) {
                for o in n.outputs() {
                    if !reached.contains(&o) {
                        reached.push(o);
                    }
                }
            }
        }
        if reached.len() == before {
            return reached;
        }
    }
}

/// Section 3.3's robustness, for every vision source: no path carries the
/// altimeter into y_v but the tracked source's depth node, which only the
/// first map reads (the open-loop test above: a fault after it changes no
/// bit of y_v).
#[test]
fn for_every_vision_source_no_path_but_the_first_map_s_carries_the_altimeter_into_y_v() {
    let trajectory = std::env::temp_dir().join(format!("hg-robust-{}.txt", std::process::id()));
    std::fs::write(&trajectory, "1.0 0 0 0 0 0 0 1\n1.1 0 0 0.01 0 0 0 1\n").unwrap();
    let replay = format!("slam.replay_file={}", trajectory.display());
    for (source, extra) in [
        ("emulated", vec![]),
        (
            "replay",
            vec![replay.clone(), "slam.replay_height_m=1.0".to_string()],
        ),
        ("external", vec!["slam.replay_height_m=1.0".to_string()]),
        ("tracked", vec![]),
    ] {
        let mut sets = extra;
        sets.push(format!("slam.source={source}"));
        let s = Scenario::load("bebop-hover")
            .unwrap()
            .with_sets(&sets)
            .unwrap();
        let pose = hoverguard_schemas::Stream::Pose.name();
        let all = reached_from(&s, hoverguard_schemas::Stream::Altimeter.name(), &[]);
        let without_depth =
            reached_from(&s, hoverguard_schemas::Stream::Altimeter.name(), &["depth"]);
        assert!(
            !without_depth.contains(&pose),
            "{source}: {without_depth:?}"
        );
        // the altimeter does reach the controller's streams: the search works
        assert!(
            all.contains(&hoverguard_schemas::Stream::Thrust.name()),
            "{source}: {all:?}"
        );
        assert_eq!(
            all.contains(&pose),
            source == "tracked",
            "{source}: {all:?}"
        );
    }
    let _ = std::fs::remove_file(&trajectory);
}
