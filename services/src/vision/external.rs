//! The `external` vision source's protocol: a real SLAM's camera poses as
//! UDP datagrams of text lines, sent to `slam.external_listen` on loopback.
//!
//! Each line is one pose, TUM's line plus an optional tracking state:
//!
//! ```text
//! timestamp tx ty tz qx qy qz qw [ok|lost|uninitialised]
//! ```
//!
//! - the pose is ORB-SLAM's (`CameraTrajectory.txt`): the camera relative to
//!   the first camera frame, which is taken as the camera of a level vehicle
//!   at `slam.replay_height_m`;
//! - the timestamp is in flight seconds: the capture time of the frame the
//!   pose is of (the frames' and the dump's clock);
//! - no state means `ok`; `#` starts a comment; a datagram may hold many lines.
//!
//! Poses may come early (a whole file at once) or late (a SLAM's latency):
//! at flight time t the source uses the newest pose stamped at or before t.
//! A resent pose (same timestamp) replaces the one held.

use super::camera::{CameraConfig, CameraPose};
use super::tum::{pose_of_words, StampedPose, TumError};
use hoverguard_schemas::{TRACKING_LOST, TRACKING_OK, TRACKING_UNINITIALISED};
use std::collections::VecDeque;

/// Most poses held ahead of the flight's time.
pub const MAX_HELD: usize = 256;

/// One pose as the flight uses it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Record {
    /// Capture time [s].
    pub t: f64,
    /// The vehicle's altitude from the pose [m].
    pub y_v: f64,
    /// `TRACKING_OK`, `TRACKING_LOST` or `TRACKING_UNINITIALISED`.
    pub tracking: u8,
}

/// The poses received and not yet passed by the flight's time, oldest first.
#[derive(Clone, Debug)]
pub struct ExternalPoses {
    cam: CameraConfig,
    c0: CameraPose,
    held: VecDeque<Record>,
}

impl ExternalPoses {
    /// `height_m`: the vehicle's altitude at the SLAM's first frame.
    pub fn new(cam: &CameraConfig, height_m: f64) -> Self {
        Self {
            cam: cam.clone(),
            c0: CameraPose::of_vehicle(cam, nalgebra::Vector3::new(0.0, 0.0, height_m)),
            held: VecDeque::new(),
        }
    }

    /// Takes the poses of one datagram: how many lines were taken, and the
    /// first bad line's problem (its good lines are taken all the same).
    pub fn offer(&mut self, datagram: &[u8]) -> (usize, Option<String>) {
        let Ok(text) = std::str::from_utf8(datagram) else {
            return (0, Some("the datagram is not UTF-8 text".into()));
        };
        let (mut taken, mut bad) = (0, None);
        for (i, raw) in text.lines().enumerate() {
            match parse_line(i + 1, raw) {
                Ok(None) => {}
                Ok(Some((p, tracking))) => {
                    self.hold(Record {
                        t: p.t,
                        y_v: crate::vision::odometry::first_frame_altitude(
                            &self.cam, &self.c0, &p.pose,
                        ),
                        tracking,
                    });
                    taken += 1;
                }
                Err(e) => {
                    bad.get_or_insert(e.to_string());
                }
            }
        }
        (taken, bad)
    }

    /// Holds `r` in time order; a pose of the same time replaces the one held.
    pub fn hold(&mut self, r: Record) {
        let i = self.held.partition_point(|h| h.t < r.t);
        match self.held.get_mut(i) {
            Some(h) if h.t == r.t => *h = r,
            _ => self.held.insert(i, r),
        }
        while self.held.len() > MAX_HELD {
            self.held.pop_front();
        }
    }

    /// The newest pose stamped at or before `t`, dropping every older one
    /// (never used again); None if no pose is that old.
    pub fn take_at(&mut self, t: f64) -> Option<Record> {
        let n = self.held.partition_point(|h| h.t <= t);
        if n == 0 {
            return None;
        }
        self.held.drain(..n - 1);
        self.held.pop_front()
    }

    /// The poses held, oldest first.
    pub fn held(&self) -> impl Iterator<Item = &Record> {
        self.held.iter()
    }

    pub fn clear(&mut self) {
        self.held.clear();
    }
}

/// One line: None for a blank or comment line.
pub fn parse_line(line: usize, raw: &str) -> Result<Option<(StampedPose, u8)>, TumError> {
    let l = raw.split('#').next().unwrap_or("").trim();
    if l.is_empty() {
        return Ok(None);
    }
    let words: Vec<&str> = l.split_whitespace().collect();
    let (pose, tracking) = match words.len() {
        8 => (&words[..], TRACKING_OK),
        9 => (
            &words[..8],
            match words[8] {
                "ok" => TRACKING_OK,
                "lost" => TRACKING_LOST,
                "uninitialised" | "uninitialized" => TRACKING_UNINITIALISED,
                other => {
                    return Err(TumError::Tracking {
                        line,
                        state: other.to_string(),
                    })
                }
            },
        ),
        got => return Err(TumError::Words { line, got }),
    };
    let p = pose_of_words(line, pose)?;
    if p.t < 0.0 {
        return Err(TumError::BeforeFlight { line, t: p.t });
    }
    Ok(Some((p, tracking)))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn poses() -> ExternalPoses {
        ExternalPoses::new(&CameraConfig::default(), 1.0)
    }

    #[test]
    fn the_first_frame_is_the_initial_height_and_a_climb_adds_to_it() {
        let mut p = poses();
        let cam = CameraConfig::default();
        let c0 = CameraPose::of_vehicle(&cam, nalgebra::Vector3::new(0.0, 0.0, 1.0));
        let c1 = CameraPose::of_vehicle(&cam, nalgebra::Vector3::new(0.0, 0.0, 1.25));
        // camera 1 in camera 0's frame: the same axes, moved by R_wc0ᵀ·Δc
        let d = c0.r_wc.transpose() * (c1.centre - c0.centre);
        let text = format!(
            "# a comment\n0.5 0 0 0 0 0 0 1\n\n0.6 {} {} {} 0 0 0 1 ok\n",
            d.x, d.y, d.z
        );
        assert_eq!(p.offer(text.as_bytes()), (2, None));
        let a = p.take_at(0.55).unwrap();
        assert_eq!((a.t, a.tracking), (0.5, TRACKING_OK));
        assert!((a.y_v - 1.0).abs() < 1e-12, "{}", a.y_v);
        let b = p.take_at(10.0).unwrap();
        assert!((b.y_v - 1.25).abs() < 1e-12, "{}", b.y_v);
        assert_eq!(p.take_at(10.0), None);
    }

    #[test]
    fn poses_ahead_wait_their_time_and_a_resend_replaces() {
        let mut p = poses();
        p.offer(b"0.3 0 0 0 0 0 0 1\n0.1 0 0 0 0 0 0 1 lost\n0.2 0 0 0 0 0 0 1\n");
        p.offer(b"0.2 0 0 0 0 0 0 1 uninitialised\n");
        assert_eq!(p.take_at(0.05), None);
        // 0.1 is passed over: 0.2 is the newest at 0.25, as resent
        let r = p.take_at(0.25).unwrap();
        assert_eq!((r.t, r.tracking), (0.2, TRACKING_UNINITIALISED));
        assert_eq!(p.held().map(|r| r.t).collect::<Vec<_>>(), vec![0.3]);
    }

    #[test]
    fn bad_lines_are_named_and_the_good_ones_kept() {
        let mut p = poses();
        let (n, e) = p.offer(b"0.1 0 0 0 0 0 0 1\n0.2 0 0 0 0 0 0 1 dizzy\n0.3 0 0 nan 0 0 0 1\n");
        assert_eq!(n, 1);
        assert!(e.unwrap().contains("line 2: tracking state `dizzy`"));
        let (n, e) = p.offer(b"0.3 0 0 0 0 0 0 2\n");
        assert_eq!(n, 0);
        assert!(e.unwrap().contains("norm"));
        let (_, e) = p.offer(b"-1 0 0 0 0 0 0 1\n");
        assert!(e.unwrap().contains("before the flight"));
        let (_, e) = p.offer(&[0xff, 0xfe]);
        assert!(e.unwrap().contains("UTF-8"));
        let (_, e) = p.offer(b"1 2 3\n");
        assert!(e.unwrap().contains("got 3 words"));
    }

    #[test]
    fn at_most_max_held_poses_are_held() {
        let mut p = poses();
        for i in 0..MAX_HELD + 10 {
            p.hold(Record {
                t: i as f64,
                y_v: 1.0,
                tracking: TRACKING_OK,
            });
        }
        assert_eq!(p.held().count(), MAX_HELD);
        assert_eq!(p.held().next().unwrap().t, 10.0);
    }
}
