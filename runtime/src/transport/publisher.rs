//! A stream's publisher: it loans a sample, the node writes it in place,
//! and it sends and notifies.

use crate::clock::monotonic_ns;
use hoverguard_schemas::Sample;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher as IoxPublisher;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;

use super::error::*;

pub struct Publisher<T: Sample> {
    pub(super) publisher: IoxPublisher<ipc::Service, T, ()>,
    pub(super) notifier: Notifier<ipc::Service>,
    pub(super) seq: u64,
    pub(super) version: u32,
    pub(super) incarnation: u32,
    pub(super) stream: &'static str,
}

/// A sample loaned from shared memory, written in place and then sent with
/// [`Publisher::send`]; dropping it unsent returns it.
pub struct Loan<T: Sample>(iceoryx2::sample_mut::SampleMut<ipc::Service, T, ()>);

impl<T: Sample> std::ops::Deref for Loan<T> {
    type Target = T;
    fn deref(&self) -> &T {
        self.0.payload()
    }
}

impl<T: Sample> std::ops::DerefMut for Loan<T> {
    fn deref_mut(&mut self) -> &mut T {
        self.0.payload_mut()
    }
}

impl<T: Sample> Publisher<T> {
    /// A sample in shared memory, set to `T::default()`, for the caller to
    /// write in place.
    pub fn loan(&mut self) -> Result<Loan<T>, TransportError> {
        self.publisher
            .loan()
            .map(Loan)
            .map_err(|e| TransportError::Send {
                stream: self.stream,
                what: "loan a sample",
                source: e.into(),
            })
    }

    /// A sample in shared memory holding whatever bytes its chunk last held,
    /// for a writer that overwrites all of it (an image): `loan` would write
    /// `T::default()` first, a second pass over a megabyte.
    pub fn loan_in_place(&mut self) -> Result<Loan<T>, TransportError> {
        let uninit = self
            .publisher
            .loan_uninit()
            .map_err(|e| TransportError::Send {
                stream: self.stream,
                what: "loan a sample",
                source: e.into(),
            })?;
        // SAFETY: T is Pod, so every bit pattern is a valid T, and the chunk
        // is mapped shared memory, zero-filled when created and since then
        // only ever written with whole T values.
        Ok(Loan(unsafe { uninit.assume_init() }))
    }

    /// Stamps the header of a written loan and sends it: validate → send →
    /// notify. Returns the publish time written into the header.
    pub fn send(&mut self, tick: u64, mut loan: Loan<T>) -> Result<u64, TransportError> {
        let now = self.stamp(tick, &mut loan)?;
        self.transmit(loan)?;
        Ok(now)
    }

    /// Validates a written loan and stamps its header for tick `tick`;
    /// returns the publish time written.
    pub fn stamp(&mut self, tick: u64, loan: &mut Loan<T>) -> Result<u64, TransportError> {
        if let Err(field) = loan.validate() {
            return Err(TransportError::NonFinite {
                stream: self.stream,
                tick,
                field,
            });
        }
        let now = monotonic_ns();
        *loan.header_mut() = hoverguard_schemas::Header {
            tick,
            publish_ns: now,
            seq: self.seq,
            schema_version: self.version,
            incarnation: self.incarnation,
            checksum: 0,
        };
        // last: over everything the consumer will read
        loan.header_mut().checksum = hoverguard_schemas::checksum(&**loan);
        self.seq += 1;
        Ok(now)
    }

    /// Delivers history to subscribers that connected since the last send:
    /// a node that waits calls it, so that a restarted consumer gets the
    /// samples it must redo while nothing is being sent.
    pub fn update_connections(&self) {
        let _ = self.publisher.update_connections();
        let _ = self.notifier.update_connections();
    }

    pub fn stream(&self) -> &'static str {
        self.stream
    }

    /// Sends a stamped loan and wakes the subscribers.
    pub fn transmit(&mut self, loan: Loan<T>) -> Result<(), TransportError> {
        let stream = self.stream;
        loan.0.send().map_err(|e| TransportError::Send {
            stream,
            what: "send",
            source: e.into(),
        })?;
        self.notifier.notify().map_err(|e| TransportError::Send {
            stream,
            what: "notify",
            source: e.into(),
        })?;
        Ok(())
    }

    /// Loans, writes `value` and sends (for small samples built elsewhere).
    pub fn publish(&mut self, tick: u64, value: T) -> Result<u64, TransportError> {
        let mut loan = self.loan()?;
        *loan = value;
        self.send(tick, loan)
    }
}
