//! A node's outside input: datagrams on a UDP socket, read without blocking
//! at each release, so that a silent or flooding sender never holds a loop.

use std::io::ErrorKind;
use std::net::{SocketAddr, UdpSocket};

/// Most datagrams read at one release; the rest wait for the next.
pub const MAX_PER_RELEASE: usize = 256;

/// Why the ingress cannot listen or read.
#[derive(Debug, thiserror::Error)]
pub enum IngressError {
    #[error("cannot listen on UDP {addr}")]
    Bind {
        addr: SocketAddr,
        source: std::io::Error,
    },
    #[error("UDP {addr}")]
    Recv {
        addr: SocketAddr,
        source: std::io::Error,
    },
}

/// A bound, non-blocking UDP socket and its counts.
pub struct UdpIngress {
    socket: UdpSocket,
    addr: SocketAddr,
    buf: Vec<u8>,
    /// Datagrams read, and bytes.
    pub datagrams: u64,
    pub bytes: u64,
}

impl UdpIngress {
    pub fn bind(addr: SocketAddr) -> Result<Self, IngressError> {
        let socket = UdpSocket::bind(addr).map_err(|source| IngressError::Bind { addr, source })?;
        socket
            .set_nonblocking(true)
            .map_err(|source| IngressError::Bind { addr, source })?;
        Ok(Self {
            socket,
            addr,
            buf: vec![0; 65536],
            datagrams: 0,
            bytes: 0,
        })
    }

    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// Sends `bytes` to `to` from the bound socket, without blocking: a
    /// full socket buffer or no listener drops it (false), which telemetry
    /// may be.
    pub fn send_to(&self, bytes: &[u8], to: SocketAddr) -> bool {
        self.socket.send_to(bytes, to).is_ok()
    }

    /// Hands each datagram waiting, up to [`MAX_PER_RELEASE`], to `f`;
    /// returns how many.
    pub fn drain(&mut self, mut f: impl FnMut(&[u8])) -> Result<usize, IngressError> {
        let mut n = 0;
        while n < MAX_PER_RELEASE {
            match self.socket.recv(&mut self.buf) {
                Ok(len) => {
                    n += 1;
                    self.datagrams += 1;
                    self.bytes += len as u64;
                    f(&self.buf[..len]);
                }
                Err(e) if e.kind() == ErrorKind::WouldBlock => break,
                // a refused send of ours or a signal: nothing to read now
                Err(e)
                    if matches!(
                        e.kind(),
                        ErrorKind::Interrupted | ErrorKind::ConnectionRefused
                    ) =>
                {
                    break
                }
                Err(source) => {
                    return Err(IngressError::Recv {
                        addr: self.addr,
                        source,
                    })
                }
            }
        }
        Ok(n)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn datagrams_come_whole_in_order_and_an_empty_socket_does_not_block() {
        let mut i = UdpIngress::bind("127.0.0.1:0".parse().unwrap()).unwrap();
        let addr = i.socket.local_addr().unwrap();
        let mut got = Vec::new();
        assert_eq!(i.drain(|d| got.push(d.to_vec())).unwrap(), 0);
        let tx = UdpSocket::bind("127.0.0.1:0").unwrap();
        tx.send_to(b"one\ntwo", addr).unwrap();
        tx.send_to(b"three", addr).unwrap();
        // loopback delivers before send_to returns, but allow the kernel a moment
        let mut n = 0;
        for _ in 0..100 {
            n += i.drain(|d| got.push(d.to_vec())).unwrap();
            if n == 2 {
                break;
            }
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
        assert_eq!(got, vec![b"one\ntwo".to_vec(), b"three".to_vec()]);
        assert_eq!((i.datagrams, i.bytes), (2, 12));
    }

    #[test]
    fn an_address_in_use_is_named() {
        let a = UdpIngress::bind("127.0.0.1:0".parse().unwrap()).unwrap();
        let addr = a.socket.local_addr().unwrap();
        let e = UdpIngress::bind(addr).err().unwrap().to_string();
        assert!(e.contains(&addr.to_string()), "{e}");
    }
}
