//! The writer against the `mcap` crate's own reader: a whole file, and one
//! cut after a flush.

use super::events::EventTail;
use super::writer::{FlightMcap, EVENTS_TOPIC, FLUSH_EVERY};
use hoverguard_schemas::{FaultStatusSample, PlantTruth};
use std::collections::BTreeMap;
use std::path::Path;

fn truth(k: u64) -> PlantTruth {
    let mut t = PlantTruth {
        z: k as f64 * 0.01,
        ..Default::default()
    };
    t.header.tick = k;
    t.header.publish_ns = 1_000 + k * 10_000_000;
    t
}

fn open(dir: &Path) -> FlightMcap {
    let meta = [(
        "flight",
        BTreeMap::from([("seed".to_string(), "3".to_string())]),
    )];
    FlightMcap::create(&dir.join("flight.mcap"), &meta).unwrap()
}

#[test]
fn a_finished_file_has_every_message_its_indexes_and_attachments() {
    let d = tempfile::tempdir().unwrap();
    let mut m = open(d.path());
    for k in 0..300 {
        m.sample(&truth(k), truth(k).header.publish_ns).unwrap();
        if k % 7 == 0 {
            let mut f = FaultStatusSample::default();
            f.header.tick = k;
            m.sample(&f, k).unwrap();
        }
    }
    std::fs::write(
        d.path().join("events.jsonl"),
        "{\"event\":\"launch\",\"t_ns\":5}\n{\"event\":\"cut",
    )
    .unwrap();
    let mut tail = EventTail::new(&d.path().join("events.jsonl"));
    tail.follow(&mut m).unwrap();
    std::fs::write(d.path().join("a.hgrm"), "p50 1\n").unwrap();
    let n = m.finish(d.path(), &[d.path().join("a.hgrm")], 9).unwrap();
    let bytes = std::fs::read(d.path().join("flight.mcap")).unwrap();
    assert_eq!(n, bytes.len() as u64);
    let sum = mcap::Summary::read(&bytes).unwrap().expect("a summary");
    assert!(!sum.chunk_indexes.is_empty(), "chunk indexes for seeking");
    assert_eq!(sum.attachment_indexes.len(), 1);
    assert_eq!(sum.attachment_indexes[0].name, "a.hgrm");
    assert_eq!(sum.metadata_indexes[0].name, "flight");
    let st = sum.stats.unwrap();
    assert_eq!(st.message_count, 300 + 43 + 1, "the cut event line waits");
    let mut by: BTreeMap<String, u64> = BTreeMap::new();
    for msg in mcap::MessageStream::new(&bytes).unwrap() {
        let msg = msg.unwrap();
        *by.entry(msg.channel.topic.clone()).or_default() += 1;
        if msg.channel.topic == "/truth" {
            let v: serde_json::Value = serde_json::from_slice(&msg.data).unwrap();
            let k = v["header"]["tick"].as_u64().unwrap();
            assert_eq!(msg.log_time, truth(k).header.publish_ns);
            assert_eq!(v["z"].as_f64(), Some(k as f64 * 0.01));
        }
    }
    assert_eq!(by["/truth"], 300);
    assert_eq!(by["/fault_status"], 43);
    assert_eq!(by[EVENTS_TOPIC], 1);
}

#[test]
fn a_file_cut_after_a_flush_keeps_every_message_before_it() {
    let d = tempfile::tempdir().unwrap();
    let mut m = open(d.path());
    for k in 0..100 {
        m.sample(&truth(k), k).unwrap();
    }
    m.flushed -= FLUSH_EVERY;
    assert!(m.flush_due());
    m.flush().unwrap();
    assert!(!m.flush_due(), "written out: the next is a second away");
    for k in 100..150 {
        m.sample(&truth(k), k).unwrap();
    }
    // cut while a chunk is half written: part of it may be on disk
    let cut = std::fs::read(d.path().join("flight.mcap")).unwrap();
    drop(m);
    let opts = mcap::read::Options::IgnoreEndMagic.into();
    let mut ticks = Vec::new();
    for msg in mcap::MessageStream::new_with_options(&cut, opts).unwrap() {
        match msg {
            Ok(msg) => ticks.push(msg.log_time),
            Err(_) => break,
        }
    }
    assert_eq!(ticks, (0..100).collect::<Vec<u64>>());
}
