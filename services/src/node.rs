//! A node: one periodic loop of the flight as one pure step over typed
//! samples. Both executors run the same impl: the lockstep flight
//! ([`crate::sim`]) over an in-memory bus, and the process runner
//! ([`crate::process`]) over iceoryx2 shared memory, where the inputs are
//! borrowed from received samples and the outputs are the loans themselves.

use crate::ftc_control::Law;
use crate::process::error::ProcessError;
use crate::process::host::Host;
use crate::process::ports::{InPort, OutPort, PortMaker};
use crate::rng::RngKind;
use crate::scenario::Scenario;
use crate::snapshot::SnapshotError;
use hoverguard_runtime::periodic::Release;
use hoverguard_runtime::transport::{Loan, TransportError};
use hoverguard_runtime::{Schedule, TickCtx};
use hoverguard_schemas::Sample;
use std::any::Any;
use std::cell::UnsafeCell;

/// Why a node could not be built: the trait's error, defined with the
/// checks it wraps.
pub use crate::check::NodeError;

/// A node's outside input ([`Node::ingress`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Ingress {
    Udp(std::net::SocketAddr),
    Commands,
}

/// What a node's step made for the outside ([`Node::take_outbox`]).
#[derive(Default)]
pub struct Outbox {
    pub datagrams: Vec<Vec<u8>>,
    pub commands: Vec<hoverguard_schemas::CommandSample>,
}

/// What a node knows of its flight beyond the scenario.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RunArgs {
    pub law: Law,
    pub seed: u64,
    pub rng: RngKind,
    /// The flight's schedule, for a node that checks a sub-rate with `ctx.due`.
    pub schedule: Schedule,
    /// The SIMD level at which a batch of this node's flights steps (the
    /// plant's; bit for bit the same at every level).
    pub lanes: hoverguard_runtime::lanes::Lanes,
}

/// One periodic loop as a pure step: it reads borrowed input samples, writes
/// its output samples in place, and does no I/O.
pub trait Node: Send + Sized + 'static {
    /// The samples it reads (a tuple of [`Sample`] types).
    type In: Ports;
    /// The samples it writes (a tuple of [`Sample`] types).
    type Out: Ports;
    /// Its whole state as one fixed-size plain sample (see [`NodeState`]).
    type State: NodeState<Self>;

    fn new(s: &Scenario, a: &RunArgs) -> Result<Self, NodeError>;

    /// One release at `ctx.tick`. Every output field is written from the
    /// node's state: an executor may hand in a fresh loan or last tick's slot.
    fn step(
        &mut self,
        ctx: &TickCtx<'_>,
        input: <Self::In as Ports>::Refs<'_>,
        out: <Self::Out as Ports>::Muts<'_>,
    );

    /// An outside input it reads without blocking, or None: a UDP socket
    /// (the `external` vision source's, the `mavlink` endpoint's), or the
    /// `commands` stream a ground station's commands come on. Only the
    /// processes have an outside: the lockstep executor refuses a UDP one,
    /// and gives the commands a launch recorded (`runtime sim --inputs`).
    fn ingress(&self) -> Option<Ingress> {
        None
    }

    /// One datagram of the ingress (for `commands`, one sample's bytes),
    /// handed in before the step of the first release after it arrived:
    /// the items taken, and the first bad one's problem. Pure: the
    /// executor does the I/O, and records each for the lockstep replay.
    fn offer(&mut self, _datagram: &[u8]) -> (usize, Option<String>) {
        (0, None)
    }

    /// Where its outbox's datagrams go (the ground station), or None.
    fn egress(&self) -> Option<std::net::SocketAddr> {
        None
    }

    /// What its last step made for the outside, taken by the process
    /// executor after the step: datagrams for [`Node::egress`], commands
    /// for the `commands` stream. The lockstep executor has no outside.
    fn take_outbox(&mut self, _out: &mut Outbox) {}

    /// It publishes on `commands` (through its outbox).
    fn publishes_commands(&self) -> bool {
        false
    }

    /// Outputs of tick 0, for a node whose outputs lead its inputs by a
    /// release ([`Node::LEAD`] = 1): the plant's truth(0) exists before any thrust.
    fn initial(&self, _out: <Self::Out as Ports>::Muts<'_>) {}

    /// 1: the outputs of a step at release k are the samples of a later
    /// tick, k + `NodeDecl::lead_ticks` (k + 1 for the plant), so that its
    /// step may take that long; 0: of the step's own tick.
    const LEAD: u64 = 0;

    /// The whole state, by [`NodeState::of`]: what a restart restores.
    fn snapshot(&self) -> Self::State {
        Self::State::of(self)
    }
    /// [`NodeState::restore_into`] this node.
    fn restore(&mut self, s: &Self::State) {
        s.restore_into(self);
    }

    /// Bit i set: the last step used a reading of input i that its producer
    /// flagged invalid (`SENSOR_*_REJECT`), as it does with
    /// `mitigation.reject_invalid` off. The harness's judge counts these.
    fn used_flagged(&self) -> u64 {
        0
    }

    /// The most heap its steps hold at once beyond what [`Node::new`] made
    /// (a tracker's pyramids): the process grows its heap by this before
    /// the memory lock, so that no step faults a page in. 0 for most nodes.
    fn heap_bytes(&self) -> usize {
        0
    }

    /// The most bytes of state beyond [`Node::State`]'s fixed size: a
    /// tracker's map and the frames it tracks from. 0 for most nodes.
    const BULK_STATE_BYTES: usize = 0;

    /// Writes the state beyond `State` into `out` (`BULK_STATE_BYTES`
    /// long) and returns the bytes used.
    fn snapshot_bulk(&self, _out: &mut [u8]) -> usize {
        0
    }

    /// Restores what [`Node::snapshot_bulk`] wrote; on an error the node
    /// is as it was.
    fn restore_bulk(&mut self, bytes: &[u8]) -> Result<(), SnapshotError> {
        if bytes.is_empty() {
            Ok(())
        } else {
            Err(SnapshotError::BulkForNone(bytes.len()))
        }
    }

    /// Steps the same node of several flights of one tick (the lockstep
    /// executor's batch). Override to share work across flights; the result
    /// must equal stepping each alone.
    fn step_batch(nodes: &mut [Self], ctx: &TickCtx<'_>, io: &mut BatchIo<'_, Self>) {
        for (i, n) in nodes.iter_mut().enumerate() {
            let (input, out) = io.get(i);
            n.step(ctx, input, out);
        }
    }
}

/// A node's whole snapshot as bytes: its `State`, then its bulk state.
pub fn snapshot_bytes<N: Node>(n: &N) -> Vec<u8> {
    let mut v = bytemuck::bytes_of(&n.snapshot()).to_vec();
    let fixed = v.len();
    if N::BULK_STATE_BYTES > 0 {
        v.resize(fixed + N::BULK_STATE_BYTES, 0);
        let used = n.snapshot_bulk(&mut v[fixed..]);
        v.truncate(fixed + used);
    }
    v
}

/// Restores a snapshot made by [`snapshot_bytes`] (or carried by a
/// `NodeSnapshot`/`BulkSnapshot` sample); bytes of another size are refused.
pub fn restore_bytes<N: Node>(n: &mut N, bytes: &[u8]) -> Result<(), SnapshotError> {
    let fixed = std::mem::size_of::<N::State>();
    let fits = bytes.len() == fixed
        || (N::BULK_STATE_BYTES > 0
            && (fixed..=fixed + N::BULK_STATE_BYTES).contains(&bytes.len()));
    if !fits {
        return Err(SnapshotError::Size {
            got: bytes.len(),
            fixed,
            bulk_max: N::BULK_STATE_BYTES,
        });
    }
    let st: N::State = bytemuck::try_pod_read_unaligned(&bytes[..fixed])
        .map_err(|cast| SnapshotError::Cast { fixed, cast })?;
    // the bulk first: its errors leave the node as it was
    n.restore_bulk(&bytes[fixed..])?;
    n.restore(&st);
    Ok(())
}

/// Resolved slots of one flight's bus for one node: inputs then outputs.
pub struct Wiring<N: Node> {
    pub(crate) ins: <N::In as Ports>::Ptrs,
    pub(crate) outs: <N::Out as Ports>::Ptrs,
}

/// The inputs and outputs of each flight of a batch, one flight at a time.
pub struct BatchIo<'a, N: Node> {
    pub(crate) wiring: &'a [Wiring<N>],
    /// The tick whose samples the outputs are (stamped into their headers).
    pub(crate) tick: u64,
}

impl<N: Node> BatchIo<'_, N> {
    /// Flight `i`'s inputs and outputs, borrowed until the next call.
    #[inline]
    pub fn get(&mut self, i: usize) -> (<N::In as Ports>::Refs<'_>, <N::Out as Ports>::Muts<'_>) {
        let w = &self.wiring[i];
        // SAFETY: every slot is its own heap cell of its bus, which outlives
        // the batch; `Graph` checks that a node's inputs and outputs are
        // distinct streams, so these references never alias; `&mut self`
        // keeps one flight's references alive at a time.
        N::Out::stamp(w.outs, self.tick);
        unsafe { (N::In::refs(w.ins), N::Out::muts(w.outs)) }
    }

    /// Flight `i`'s outputs again, after a [`BatchIo::get`] of this tick
    /// stamped them, borrowed until the next call.
    #[inline]
    pub fn outs(&mut self, i: usize) -> <N::Out as Ports>::Muts<'_> {
        // SAFETY: as for `get`
        unsafe { N::Out::muts(self.wiring[i].outs) }
    }
}

/// A node's whole state as one fixed-size plain sample: random generators,
/// filters, integrators, queues, open alarm episodes. Restoring it into a
/// node built from the same scenario continues the flight bit for bit.
pub trait NodeState<N>: bytemuck::Pod + Send {
    fn of(n: &N) -> Self;
    fn restore_into(&self, n: &mut N);
}

/// A node with no state beyond its scenario.
impl<N> NodeState<N> for () {
    fn of(_: &N) -> Self {}
    fn restore_into(&self, _: &mut N) {}
}

/// One flight's samples in lockstep: a slot per stream of the graph, each in
/// a cell of its own so that a node may read some while it writes others.
pub struct Bus {
    slots: Vec<(&'static str, Box<dyn Any + Send>)>,
    raw: Vec<RawSlot>,
}

/// A slot seen as bytes, for what acts on every stream alike (the lockstep
/// form of transport faults).
#[derive(Clone, Copy)]
pub(crate) struct RawSlot {
    pub name: &'static str,
    pub size: usize,
    pub ptr: SlotPtr<u8>,
    /// (header tick, [`Sample::link_key`]) of the sample at `ptr`.
    pub key: unsafe fn(*const u8) -> (u64, u64),
}

/// # Safety
/// `p` points at a live `T`.
unsafe fn key_of<T: Sample>(p: *const u8) -> (u64, u64) {
    let s = &*(p as *const T);
    (s.header().tick, s.link_key(s.header().tick))
}

impl Bus {
    pub(crate) fn new() -> Self {
        Self {
            slots: Vec::new(),
            raw: Vec::new(),
        }
    }

    /// Adds the slot of stream `T::NAME` if it is not there yet.
    pub(crate) fn add<T: Sample>(&mut self) {
        if !self.slots.iter().any(|(n, _)| *n == T::NAME) {
            // zeroed in place, on the heap: a sample may be megabytes (a
            // depth image), too large to pass through a thread's stack
            // SAFETY: `T: Pod`, all-zero bytes are a valid `T` (and its
            // `Default`); `UnsafeCell<T>` has `T`'s layout
            let cell: Box<UnsafeCell<T>> = unsafe { Box::new_zeroed().assume_init() };
            self.raw.push(RawSlot {
                name: T::NAME,
                size: size_of::<T>(),
                ptr: SlotPtr(cell.get() as *mut u8),
                key: key_of::<T>,
            });
            self.slots.push((T::NAME, cell));
        }
    }

    /// Stream `name`'s slot as bytes.
    pub(crate) fn raw(&self, name: &str) -> Option<RawSlot> {
        self.raw.iter().find(|r| r.name == name).copied()
    }

    /// The slot of `T`'s stream. Panics when the graph has no such stream
    /// or it carries another type: a graph bug, caught when the flight is built.
    pub(crate) fn ptr<T: Sample>(&self) -> *mut T {
        let (_, b) = self
            .slots
            .iter()
            .find(|(n, _)| *n == T::NAME)
            .unwrap_or_else(|| panic!("no bus slot for stream `{}`", T::NAME));
        b.downcast_ref::<UnsafeCell<T>>()
            .unwrap_or_else(|| panic!("stream `{}` carries another type", T::NAME))
            .get()
    }

    /// Stream `T`'s sample, borrowed for `f`.
    pub fn with<T: Sample, R>(&self, f: impl FnOnce(&T) -> R) -> R {
        // SAFETY: as `get`; the borrow ends with `f`, before any step.
        f(unsafe { &*self.ptr::<T>() })
    }

    /// A copy of stream `T`'s sample.
    pub fn get<T: Sample>(&self) -> T {
        // SAFETY: no reference into the slot outlives a node's step.
        unsafe { *self.ptr::<T>() }
    }
}

/// A tuple of sample types: the inputs or outputs of a node.
pub trait Ports: 'static {
    type Refs<'a>;
    type Muts<'a>;
    /// Raw slot pointers of one bus, resolved once per flight.
    type Ptrs: Copy + Send;
    /// Stream names, in tuple order.
    fn names() -> Vec<&'static str>;
    /// Adds the tuple's slots to a bus.
    fn add_to(bus: &mut Bus);
    fn resolve(bus: &Bus) -> Self::Ptrs;
    /// # Safety
    /// The pointers come from one live bus and nothing else borrows them.
    unsafe fn refs<'a>(p: Self::Ptrs) -> Self::Refs<'a>;
    /// # Safety
    /// As for [`Ports::refs`], and the pointers are distinct.
    unsafe fn muts<'a>(p: Self::Ptrs) -> Self::Muts<'a>;
    /// Stamps the tick into every sample's header (nothing may borrow them).
    fn stamp(p: Self::Ptrs, tick: u64);
    /// Sample sizes, in tuple order.
    fn sizes() -> Vec<usize>;
    /// Copies every sample of `from` over `to`.
    /// # Safety
    /// As for [`Ports::muts`], for both sets of pointers, which are distinct.
    unsafe fn copy(from: Self::Ptrs, to: Self::Ptrs);

    // The same tuple as a process's ports.
    type InPorts;
    type OutPorts;
    type Loans;
    fn open_in(m: &PortMaker<'_>) -> Result<Self::InPorts, ProcessError>;
    fn open_out(m: &PortMaker<'_>) -> Result<Self::OutPorts, ProcessError>;
    /// Waits for every input in force at tick `k`; `between` runs between waits.
    fn wait_in(
        p: &mut Self::InPorts,
        h: &Host,
        r: &Release,
        k: u64,
        between: &mut dyn FnMut() -> bool,
    ) -> Result<(), ProcessError>;
    /// Delivers history to subscribers that connected since the last send.
    fn refresh(p: &Self::OutPorts);
    /// Connects each input to the publishers that came since its last receive.
    fn connect_in(p: &Self::InPorts);
    fn in_refs(p: &Self::InPorts) -> Self::Refs<'_>;
    fn loan(p: &mut Self::OutPorts) -> Result<Self::Loans, TransportError>;
    fn loan_muts(l: &mut Self::Loans) -> Self::Muts<'_>;
    /// Sends every loan as the samples of `tick`; the publish time of the first.
    fn send(p: &mut Self::OutPorts, l: Self::Loans, tick: u64) -> Result<u64, ProcessError>;
    /// Logs each input's take of this release with the step's verdict:
    /// bit i of `flagged`, [`Node::used_flagged`].
    fn stepped(p: &mut Self::InPorts, flagged: u64) -> Result<(), ProcessError>;
    fn record_in(p: &Self::InPorts, h: &Host, consumer: &str) -> Result<(), ProcessError>;
}

/// A raw pointer that may cross threads with the bus it points into.
#[derive(Debug)]
pub struct SlotPtr<T>(pub(crate) *mut T);
impl<T> Clone for SlotPtr<T> {
    fn clone(&self) -> Self {
        *self
    }
}
impl<T> Copy for SlotPtr<T> {}
// SAFETY: see `Bus`.
unsafe impl<T: Send> Send for SlotPtr<T> {}

macro_rules! ports {
    ($($t:ident . $i:tt),*) => {
        #[allow(clippy::unused_unit)]
        impl<$($t: Sample),*> Ports for ($($t,)*) {
            type Refs<'a> = ($(&'a $t,)*);
            type Muts<'a> = ($(&'a mut $t,)*);
            type Ptrs = ($(SlotPtr<$t>,)*);
            fn names() -> Vec<&'static str> {
                vec![$($t::NAME),*]
            }
            fn add_to(_bus: &mut Bus) {
                $(_bus.add::<$t>();)*
            }
            fn resolve(_bus: &Bus) -> Self::Ptrs {
                ($(SlotPtr(_bus.ptr::<$t>()),)*)
            }
            #[allow(clippy::unused_unit)]
            unsafe fn refs<'a>(_p: Self::Ptrs) -> Self::Refs<'a> {
                ($(&*_p.$i.0,)*)
            }
            #[allow(clippy::unused_unit)]
            unsafe fn muts<'a>(_p: Self::Ptrs) -> Self::Muts<'a> {
                ($(&mut *_p.$i.0,)*)
            }
            #[inline]
            fn stamp(_p: Self::Ptrs, _tick: u64) {
                // SAFETY: called before a step, when nothing borrows the slots.
                // and the schema version: a header without one is a void sample
                $(unsafe {
                    let h = (*_p.$i.0).header_mut();
                    h.tick = _tick;
                    h.schema_version = hoverguard_schemas::SCHEMA_VERSION;
                })*
            }
            fn sizes() -> Vec<usize> {
                vec![$(size_of::<$t>()),*]
            }
            unsafe fn copy(_from: Self::Ptrs, _to: Self::Ptrs) {
                $(core::ptr::copy_nonoverlapping(_from.$i.0 as *const $t, _to.$i.0, 1);)*
            }

            type InPorts = ($(InPort<$t>,)*);
            type OutPorts = ($(OutPort<$t>,)*);
            type Loans = ($(Loan<$t>,)*);
            fn open_in(_m: &PortMaker<'_>) -> Result<Self::InPorts, ProcessError> {
                Ok(($(_m.input::<$t>()?,)*))
            }
            fn open_out(_m: &PortMaker<'_>) -> Result<Self::OutPorts, ProcessError> {
                Ok(($(_m.output::<$t>()?,)*))
            }
            fn wait_in(
                _p: &mut Self::InPorts,
                _h: &Host,
                _r: &Release,
                _k: u64,
                _between: &mut dyn FnMut() -> bool,
            ) -> Result<(), ProcessError> {
                $(_p.$i.wait(_h, _r, _k, _between)?;)*
                Ok(())
            }
            fn refresh(_p: &Self::OutPorts) {
                $(_p.$i.update_connections();)*
            }
            fn connect_in(_p: &Self::InPorts) {
                $(_p.$i.update_connections();)*
            }
            #[allow(clippy::unused_unit)]
            fn in_refs(_p: &Self::InPorts) -> Self::Refs<'_> {
                ($(_p.$i.get(),)*)
            }
            fn loan(_p: &mut Self::OutPorts) -> Result<Self::Loans, TransportError> {
                Ok(($(_p.$i.loan()?,)*))
            }
            #[allow(clippy::unused_unit)]
            fn loan_muts(_l: &mut Self::Loans) -> Self::Muts<'_> {
                ($(&mut *_l.$i,)*)
            }
            #[allow(unused_mut)]
            fn send(_p: &mut Self::OutPorts, _l: Self::Loans, _tick: u64) -> Result<u64, ProcessError> {
                let mut first = None;
                $(let t = _p.$i.send(_tick, _l.$i)?; first.get_or_insert(t);)*
                Ok(first.unwrap_or(0))
            }
            fn stepped(_p: &mut Self::InPorts, _flagged: u64) -> Result<(), ProcessError> {
                $(_p.$i.stepped(_flagged >> $i & 1 != 0)?;)*
                Ok(())
            }
            fn record_in(_p: &Self::InPorts, _h: &Host, _consumer: &str) -> Result<(), ProcessError> {
                $(_p.$i.record(_h, _consumer)?;)*
                Ok(())
            }
        }
    };
}

ports!();
ports!(A.0);
ports!(A.0, B.1);
ports!(A.0, B.1, C.2);
ports!(A.0, B.1, C.2, D.3);
ports!(A.0, B.1, C.2, D.3, E.4);
ports!(A.0, B.1, C.2, D.3, E.4, F.5);
