//! The typed transport over real iceoryx2 shared memory, in one process.

use hoverguard_runtime::clock::monotonic_ns;
use hoverguard_runtime::space::RunSpace;
use hoverguard_runtime::transport::{LatePolicy, Publisher, Subscriber, Transport, TransportError};
use hoverguard_schemas::{PlantTruth, Sample, SCHEMA_VERSION};

fn run_id(tag: &str) -> RunSpace {
    // short: iceoryx2's event sockets live in the run's folder
    let id = hoverguard_runtime::space::new_run_id(std::process::id(), monotonic_ns());
    RunSpace::open(&format!("t{tag}-{id}")).unwrap()
}

/// A publisher and a subscriber of plant truth, each in a process's
/// transport of its own, in a fresh run: (run, transports, subscriber,
/// publisher). Bound in that order, the run drops last.
type Link = (
    RunSpace,
    [Transport; 2],
    Subscriber<PlantTruth>,
    Publisher<PlantTruth>,
);

fn link(tag: &str) -> Link {
    let run = run_id(tag);
    let a = Transport::new(&format!("{tag}-pub"), &run, SCHEMA_VERSION).unwrap();
    let b = Transport::new(&format!("{tag}-sub"), &run, SCHEMA_VERSION).unwrap();
    let p = a.publisher::<PlantTruth>().unwrap();
    let s = b.subscriber::<PlantTruth>(16).unwrap();
    (run, [a, b], s, p)
}

#[test]
fn tick_addressed_delivery_and_nan_refusal() {
    let (run, _ends, mut s, mut p) = link("tx");
    let mut never = || false;
    for k in 0..5u64 {
        p.publish(
            k,
            PlantTruth {
                z: k as f64,
                ..Default::default()
            },
        )
        .unwrap();
    }
    // the consumer of tick 3 gets tick 3, not the newest
    let r = s
        .wait_tick(3, monotonic_ns() + 50_000_000, LatePolicy::Hold, &mut never)
        .unwrap();
    assert_eq!((r.value.header().tick, r.value.z, r.held), (3, 3.0, false));
    assert_eq!(r.value.header().schema_version, SCHEMA_VERSION);
    let r = s
        .wait_tick(4, monotonic_ns() + 50_000_000, LatePolicy::Hold, &mut never)
        .unwrap();
    assert_eq!(r.value.z, 4.0);
    // nothing for tick 5: hold gives the last value, marked late
    let r = s
        .wait_tick(5, monotonic_ns() + 5_000_000, LatePolicy::Hold, &mut never)
        .unwrap();
    assert!(r.held && r.late && r.value.z == 4.0);
    // wait gives up only at the give-up time, with an error naming the stream
    let e = s
        .wait_tick(
            5,
            monotonic_ns() + 1_000_000,
            LatePolicy::Wait {
                give_up_ns: monotonic_ns() + 20_000_000,
            },
            &mut never,
        )
        .unwrap_err();
    assert!(
        matches!(
            e,
            TransportError::Silent {
                stream: "truth",
                tick: 5,
                ..
            }
        ),
        "{e}"
    );
    // a control stream takes one publisher: a second is refused while the first lives
    let other = Transport::new("tx-intruder", &run, SCHEMA_VERSION).unwrap();
    let e = other.publisher::<PlantTruth>().err().expect("refused");
    assert!(
        matches!(
            e,
            TransportError::PublisherTaken {
                stream: "truth",
                allowed: 1
            }
        ),
        "{e}"
    );
    drop(p);
    // a sample from another thread (ports are per thread) wakes the waiter
    let run2 = RunSpace::open(run.run()).unwrap();
    let t = std::thread::spawn(move || {
        let c = Transport::new("tx-pub2", &run2, SCHEMA_VERSION).unwrap();
        let mut p2 = c.publisher::<PlantTruth>().unwrap();
        std::thread::sleep(std::time::Duration::from_millis(5));
        p2.publish(
            5,
            PlantTruth {
                z: 5.0,
                ..Default::default()
            },
        )
        .unwrap();
        std::thread::sleep(std::time::Duration::from_millis(50));
    });
    let r = s
        .wait_tick(
            5,
            monotonic_ns() + 500_000_000,
            LatePolicy::Hold,
            &mut never,
        )
        .unwrap();
    assert_eq!((r.value.z, r.held), (5.0, false));
    t.join().unwrap();
    // the slot is free again once that publisher is gone
    let mut p = other.publisher::<PlantTruth>().unwrap();
    // NaN never leaves the publisher
    let e = p
        .publish(
            6,
            PlantTruth {
                z: f64::NAN,
                ..Default::default()
            },
        )
        .unwrap_err();
    assert!(e.to_string().contains("non-finite `z`"), "{e}");
    // a stop request ends a wait at once
    let e = s
        .wait_tick(
            7,
            monotonic_ns() + 1_000_000_000,
            LatePolicy::Wait {
                give_up_ns: u64::MAX,
            },
            &mut || true,
        )
        .unwrap_err();
    assert!(matches!(e, TransportError::Stopped { .. }));
}

#[test]
fn schema_mismatch_is_refused_with_both_versions() {
    let run = run_id("ver");
    let a = Transport::new("ver-a", &run, SCHEMA_VERSION).unwrap();
    let _p = a.publisher::<PlantTruth>().unwrap();
    let b = Transport::new("ver-b", &run, SCHEMA_VERSION + 1).unwrap();
    let e = b
        .subscriber::<PlantTruth>(16)
        .err()
        .expect("mismatch refused");
    let msg = e.to_string();
    assert!(msg.contains("`truth`"), "{msg}");
    assert!(
        msg.contains(&format!("version {} here", SCHEMA_VERSION + 1)),
        "{msg}"
    );
    assert!(
        msg.contains(&format!("created with version {SCHEMA_VERSION}")),
        "{msg}"
    );
}

#[test]
fn a_lost_tick_is_reported_not_skipped() {
    let run = run_id("lost");
    let a = Transport::new("lost-a", &run, SCHEMA_VERSION).unwrap();
    let mut p = a.publisher::<PlantTruth>().unwrap();
    let mut s = a.subscriber::<PlantTruth>(2).unwrap();
    for k in 0..6u64 {
        p.publish(k, PlantTruth::default()).unwrap();
    }
    // a buffer of 2 kept ticks 4 and 5; tick 1 was overwritten
    let e = s
        .wait_tick(
            1,
            monotonic_ns() + 10_000_000,
            LatePolicy::Wait { give_up_ns: 0 },
            &mut || false,
        )
        .unwrap_err();
    assert!(matches!(e, TransportError::Lost { wanted: 1, .. }), "{e}");
}

#[test]
fn a_run_of_corrupt_samples_is_dropped_one_borrow_at_a_time() {
    let (_run, _ends, mut s, mut p) = link("cr");
    let mut never = || false;
    // more corrupt samples in a row than a subscriber may borrow at once
    let n = hoverguard_schemas::LIMITS.max_borrowed as u64 * 3;
    for k in 0..n {
        let mut l = p.loan().unwrap();
        *l = PlantTruth::default();
        p.stamp(k, &mut l).unwrap();
        l.z = 1.0; // after the checksum
        p.transmit(l).unwrap();
    }
    p.publish(
        n,
        PlantTruth {
            z: 2.0,
            ..Default::default()
        },
    )
    .unwrap();
    let r = s
        .wait_tick(n, monotonic_ns() + 50_000_000, LatePolicy::Hold, &mut never)
        .unwrap();
    assert_eq!((r.value.header().tick, r.value.z), (n, 2.0));
    assert_eq!(s.corrupt, n);
}
