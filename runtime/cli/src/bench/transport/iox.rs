//! The raw iceoryx2 ports of a row, with the limits the layer gives a
//! bulk stream.

use super::sample::*;
use super::spec::*;
use anyhow::{Context, Result};
use hoverguard_runtime::space::RunSpace;
use iceoryx2::prelude::*;

/// Hoverguard's own transport in `space` (kept open while it is used), for
/// one end (`tx`, `rx`) of a layer row of `kind`.
pub(super) fn layer_transport(
    end: &str,
    kind: Kind,
    space: &RunSpace,
) -> Result<hoverguard_runtime::transport::Transport> {
    let name = format!("bench-{end}-{}", kind.name());
    Ok(hoverguard_runtime::transport::Transport::new(
        &name,
        space,
        hoverguard_schemas::SCHEMA_VERSION,
    )?)
}

pub(super) fn iox_node(
    space: &RunSpace,
    kind: Kind,
    bytes: usize,
    mode: Mode,
) -> Result<(IoxNode, String)> {
    let node = NodeBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .config(space.config())
        .create::<ipc::Service>()
        .context("iceoryx2 node")?;
    let stream = hoverguard_schemas::service_name(space.run(), stream_name(kind, bytes, mode));
    Ok((node, stream))
}

/// The raw service: the same limits the layer gives a bulk stream.
pub(super) fn iox_service<const W: usize>(
    node: &IoxNode,
    stream: &str,
) -> Result<
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, Bulk<W>, ()>,
> {
    let lim = hoverguard_schemas::limits_of(hoverguard_schemas::BULK_PREFIX);
    let name: ServiceName = stream.try_into().with_context(|| stream.to_string())?;
    node.service_builder(&name)
        .publish_subscribe::<Bulk<W>>()
        .max_publishers(lim.max_publishers)
        .max_subscribers(lim.max_subscribers)
        .subscriber_max_buffer_size(lim.subscriber_max_buffer)
        .history_size(lim.history)
        .enable_safe_overflow(true)
        .open_or_create()
        .with_context(|| format!("iceoryx2 service {stream}"))
}

pub(super) fn iox_event(
    node: &IoxNode,
    stream: &str,
) -> Result<iceoryx2::service::port_factory::event::PortFactory<ipc::Service>> {
    let e = format!("{stream}/notify");
    let name: ServiceName = e.as_str().try_into().with_context(|| e.clone())?;
    node.service_builder(&name)
        .event()
        .open_or_create()
        .with_context(|| format!("iceoryx2 event {e}"))
}

/// Sends sample `seq` through raw iceoryx2: the pattern written straight
/// into the loan, then the header; `sealed`: with the schema version and
/// the checksum, last, after the send time, as the layer's publisher does.
pub(super) fn send_raw<const W: usize>(
    publisher: &iceoryx2::port::publisher::Publisher<ipc::Service, Bulk<W>, ()>,
    seq: u64,
    sealed: bool,
) -> Result<()> {
    let mut s = publisher.loan_uninit().context("loan")?;
    let p = s.payload_mut().as_mut_ptr();
    // SAFETY: the chunk is mapped shared memory of size_of::<Bulk<W>>();
    // every word is written here before the sample is sent.
    let s = unsafe {
        let data = core::ptr::addr_of_mut!((*p).data) as *mut u64;
        for j in 0..W {
            data.add(j).write(pattern(seq, j));
        }
        let h = core::ptr::addr_of_mut!((*p).header);
        h.write(hoverguard_schemas::Header {
            tick: seq,
            publish_ns: hoverguard_runtime::clock::monotonic_ns(),
            seq,
            schema_version: if sealed {
                hoverguard_schemas::SCHEMA_VERSION
            } else {
                0
            },
            ..Default::default()
        });
        if sealed {
            (*h).checksum = hoverguard_schemas::checksum(&*p.cast::<Bulk<W>>());
        }
        s.assume_init()
    };
    s.send().context("send")?;
    Ok(())
}
