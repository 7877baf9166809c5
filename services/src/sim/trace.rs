//! The trace of a flight: one row per tick, as `trace.csv` holds it.

use hoverguard_schemas::{
    AltimeterSample, FaultStatusSample, ImuSample, PlantTruth, ThrustCommand, VelocityReference,
    VisionPose,
};
use serde::{Deserialize, Serialize};

/// The streams a trace row is made of, in [`row`]'s order.
pub type TraceStreams = (
    PlantTruth,
    AltimeterSample,
    VisionPose,
    FaultStatusSample,
    VelocityReference,
    ThrustCommand,
);

/// One sample of each of the [`TraceStreams`], borrowed.
pub type TraceRefs<'a> = (
    &'a PlantTruth,
    &'a AltimeterSample,
    &'a VisionPose,
    &'a FaultStatusSample,
    &'a VelocityReference,
    &'a ThrustCommand,
);

/// Every sample of the trace's streams as the lockstep recorder saw it
/// published, each once, in order: what a launch's monitor receives.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Published {
    pub truth: Vec<PlantTruth>,
    pub altimeter: Vec<AltimeterSample>,
    pub pose: Vec<VisionPose>,
    pub fault_status: Vec<FaultStatusSample>,
    pub v_ref: Vec<VelocityReference>,
    pub thrust: Vec<ThrustCommand>,
    /// The IMU's readings (in no trace row: `flight.mcap` only).
    pub imu: Vec<ImuSample>,
}

impl Published {
    /// Takes each sample that is new since the last look: a tick its
    /// stream has not had (a slot keeps its sample between releases).
    pub fn look(&mut self, (x, a, p, st, vr, th): TraceRefs<'_>, imu: Option<&ImuSample>) {
        fn take<T: hoverguard_schemas::Sample>(to: &mut Vec<T>, v: &T) {
            let h = v.header();
            if !h.is_void() && to.last().is_none_or(|l| l.header().tick != h.tick) {
                to.push(*v);
            }
        }
        if let Some(i) = imu {
            take(&mut self.imu, i);
        }
        take(&mut self.truth, x);
        take(&mut self.altimeter, a);
        take(&mut self.pose, p);
        take(&mut self.fault_status, st);
        take(&mut self.v_ref, vr);
        take(&mut self.thrust, th);
    }
}

/// The row of tick `k` from the samples in force at k: the one function by
/// which the lockstep recorder and the launcher's monitor log a flight.
pub fn row(k: u64, tick_s: f64, (x, a, p, st, vr, th): TraceRefs<'_>) -> TraceRow {
    TraceRow {
        t: k as f64 * tick_s,
        z: x.z,
        v: x.v,
        y_r: a.shared[0],
        dy_r: a.shared[1],
        y_i: a.shared[2],
        y_v: p.y_v,
        // the reference in force: the scenario's, or a ground station's
        z_ref: vr.z_ref,
        r1: st.r1,
        r2: st.r2,
        j_eval: st.j_eval,
        fault: st.fault,
        mode: vr.mode,
        v_ref: vr.v_ref,
        u_v: th.u_v,
        delta: a.delta,
        capture_tick: p.capture_tick,
        tracking: p.tracking,
    }
}

/// One row of `trace.csv`, logged at t_k before integration.
#[derive(Clone, Copy, Debug, PartialEq, Default, Serialize, Deserialize)]
pub struct TraceRow {
    #[serde(serialize_with = "shortest")]
    pub t: f64,
    #[serde(serialize_with = "shortest")]
    pub z: f64,
    #[serde(serialize_with = "shortest")]
    pub v: f64,
    #[serde(serialize_with = "shortest")]
    pub y_r: f64,
    #[serde(serialize_with = "shortest")]
    pub dy_r: f64,
    #[serde(serialize_with = "shortest")]
    pub y_i: f64,
    #[serde(serialize_with = "shortest")]
    pub y_v: f64,
    #[serde(serialize_with = "shortest")]
    pub z_ref: f64,
    #[serde(serialize_with = "shortest")]
    pub r1: f64,
    #[serde(serialize_with = "shortest")]
    pub r2: f64,
    #[serde(serialize_with = "shortest")]
    pub j_eval: f64,
    pub fault: u8,
    pub mode: u8,
    #[serde(serialize_with = "shortest")]
    pub v_ref: f64,
    #[serde(serialize_with = "shortest")]
    pub u_v: f64,
    #[serde(serialize_with = "shortest")]
    pub delta: f64,
    /// The tick of the frame behind y_v, and the vision source's state
    /// (`TRACKING_*`).
    pub capture_tick: u64,
    pub tracking: u8,
}

pub const TRACE_HEADER: &str =
    "t,z,v,y_r,dy_r,y_i,y_v,z_ref,r1,r2,j_eval,fault,mode,v_ref,u_v,delta,capture_tick,tracking";

/// An f64 as `{:?}` writes it, the shortest text that reads back bit for
/// bit; the csv crate's own would differ (5e-5 as `0.00005`) and move every
/// trace's bytes.
fn shortest<S: serde::Serializer>(x: &f64, s: S) -> Result<S::Ok, S::Error> {
    s.collect_str(&format_args!("{x:?}"))
}

/// `trace.csv` as it is written: its header at once (a flight that ends
/// before its first row still names its columns), then a line a row.
pub struct TraceWriter<W: std::io::Write>(csv::Writer<W>);

impl<W: std::io::Write> TraceWriter<W> {
    pub fn new(w: W) -> csv::Result<Self> {
        let mut c = csv::WriterBuilder::new().has_headers(false).from_writer(w);
        c.write_record(TRACE_HEADER.split(','))?;
        Ok(Self(c))
    }

    /// A writer that goes on after the rows `w` holds: no header.
    pub fn resume(w: W) -> Self {
        Self(csv::WriterBuilder::new().has_headers(false).from_writer(w))
    }

    pub fn row(&mut self, r: &TraceRow) -> csv::Result<()> {
        self.0.serialize(r)
    }

    /// Hands what is buffered to the file (the launcher does, mid-flight).
    pub fn flush(&mut self) -> std::io::Result<()> {
        self.0.flush()
    }

    /// The writer, flushed.
    pub fn into_inner(self) -> csv::Result<W> {
        self.0.into_inner().map_err(|e| e.into_error().into())
    }
}

/// A whole `trace.csv` of `rows`, as its bytes.
pub fn trace_bytes(rows: &[TraceRow]) -> csv::Result<Vec<u8>> {
    let mut w = TraceWriter::new(Vec::new())?;
    for r in rows {
        w.row(r)?;
    }
    w.into_inner()
}

/// The rows of a `trace.csv`; a row that does not read as one is left out,
/// and a file of other columns has none.
pub fn read_trace<R: std::io::Read>(r: R) -> Vec<TraceRow> {
    csv::Reader::from_reader(r)
        .deserialize()
        .filter_map(Result::ok)
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_row_reads_back_bit_for_bit_and_writes_as_debug_prints() {
        let r = TraceRow {
            t: 0.01,
            z: 5e-5,
            v: -0.0,
            y_r: f64::NAN,
            dy_r: f64::INFINITY,
            y_i: 1e300,
            fault: 1,
            capture_tick: 7,
            ..Default::default()
        };
        let mut w = TraceWriter::new(Vec::new()).unwrap();
        w.row(&r).unwrap();
        let text = String::from_utf8(w.into_inner().unwrap()).unwrap();
        let line = text.lines().nth(1).unwrap();
        assert_eq!(
            line,
            "0.01,5e-5,-0.0,NaN,inf,1e300,0.0,0.0,0.0,0.0,0.0,1,0,0.0,0.0,0.0,7,0"
        );
        assert_eq!(text.lines().next(), Some(TRACE_HEADER));
        let back = read_trace(text.as_bytes());
        assert_eq!(back.len(), 1);
        assert_eq!(back[0].z.to_bits(), r.z.to_bits());
        assert_eq!(back[0].v.to_bits(), r.v.to_bits());
        assert!(back[0].y_r.is_nan() && back[0].dy_r == f64::INFINITY);
        // a header of other columns: no rows
        assert!(read_trace("a,b\n1,2\n".as_bytes()).is_empty());
    }
}
