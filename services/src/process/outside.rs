//! A node's outside, for the process executor: its ingress (a UDP socket,
//! or the `commands` stream), read without blocking before each step and
//! recorded for the lockstep replay; and its outbox, sent after the step
//! (datagrams from the ingress's own socket, commands on `commands`).

use super::error::ProcessError;
use super::host::Host;
use crate::node::{Ingress, Node, Outbox};
use hoverguard_runtime::ingress::UdpIngress;
use hoverguard_runtime::record::Entry;
use hoverguard_runtime::transport::{Publisher, Subscriber, Transport};
use hoverguard_schemas::CommandSample;
use std::net::SocketAddr;

/// Commands a consumer may fall behind by before the oldest are lost.
const COMMAND_BUFFER: usize = 64;

enum Input {
    Udp(UdpIngress),
    Commands(Box<Subscriber<CommandSample>>),
}

pub(super) struct Outside {
    name: &'static str,
    input: Option<Input>,
    egress: Option<SocketAddr>,
    commands: Option<Publisher<CommandSample>>,
    outbox: Outbox,
    items: u64,
    bad: u64,
    sent: u64,
    dropped: u64,
    buf: Vec<CommandSample>,
}

impl Outside {
    pub fn open<N: Node>(
        node: &N,
        t: &Transport,
        name: &'static str,
    ) -> Result<Self, ProcessError> {
        let input = match node.ingress() {
            None => None,
            Some(Ingress::Udp(a)) => {
                let i = UdpIngress::bind(a)
                    .map_err(|source| ProcessError::Ingress { node: name, source })?;
                eprintln!("{name}: listening on UDP {a}");
                Some(Input::Udp(i))
            }
            Some(Ingress::Commands) => {
                Some(Input::Commands(Box::new(t.subscriber(COMMAND_BUFFER)?)))
            }
        };
        let commands = if node.publishes_commands() {
            Some(t.publisher::<CommandSample>()?)
        } else {
            None
        };
        Ok(Self {
            name,
            input,
            egress: node.egress(),
            commands,
            outbox: Outbox::default(),
            items: 0,
            bad: 0,
            sent: 0,
            dropped: 0,
            buf: Vec::new(),
        })
    }

    /// Connects the commands ports before the epoch.
    pub fn connect(&self) {
        if let Some(Input::Commands(s)) = &self.input {
            s.update_connections();
        }
        if let Some(p) = &self.commands {
            p.update_connections();
        }
    }

    /// What came since the last release, offered to the node before its
    /// step of tick `k` and told to the flight's record.
    pub fn offer<N: Node>(&mut self, h: &Host, node: &mut N, k: u64) -> Result<(), ProcessError> {
        let name = self.name;
        let (items, bad) = (&mut self.items, &mut self.bad);
        let mut take = |d: &[u8]| {
            if let Some(rec) = &h.record {
                rec.put(&Entry::Ingress {
                    node: name.to_string(),
                    tick: k,
                    bytes: d.to_vec(),
                });
            }
            let (n, e) = node.offer(d);
            *items += n as u64;
            if let Some(e) = e {
                *bad += 1;
                if *bad <= 5 {
                    eprintln!("{name}: an input before tick {k} was partly refused: {e}");
                }
            }
        };
        match &mut self.input {
            None => {}
            Some(Input::Udp(i)) => {
                i.drain(|d| take(d))
                    .map_err(|source| ProcessError::Ingress { node: name, source })?;
            }
            Some(Input::Commands(s)) => {
                self.buf.clear();
                s.drain(&mut self.buf)?;
                for c in &self.buf {
                    take(bytemuck::bytes_of(c));
                }
            }
        }
        Ok(())
    }

    /// Sends what the node's step of tick `k` made for the outside.
    pub fn deliver<N: Node>(&mut self, node: &mut N, k: u64) -> Result<(), ProcessError> {
        node.take_outbox(&mut self.outbox);
        let socket = match (&self.input, self.egress) {
            (Some(Input::Udp(i)), Some(to)) => Some((i, to)),
            _ => None,
        };
        for d in self.outbox.datagrams.drain(..) {
            match socket {
                Some((i, to)) if i.send_to(&d, to) => self.sent += 1,
                _ => self.dropped += 1,
            }
        }
        for c in self.outbox.commands.drain(..) {
            if let Some(p) = &mut self.commands {
                p.publish(k, c)?;
            }
        }
        Ok(())
    }

    /// The counts, for the service's log.
    pub fn report(&self) {
        let what = match &self.input {
            None if self.commands.is_none() => return,
            None => "no input".to_string(),
            Some(Input::Udp(i)) => format!("UDP {}: {} datagrams", i.addr(), i.datagrams),
            Some(Input::Commands(_)) => "commands".to_string(),
        };
        eprintln!(
            "{}: {what}, {} items taken, {} inputs with a refused part, {} datagrams sent, {} dropped",
            self.name, self.items, self.bad, self.sent, self.dropped
        );
    }
}
