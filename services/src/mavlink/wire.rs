//! MAVLink frames in and out of one datagram: CRC and signature checked
//! here, by the endpoint itself (not by a `udpin:` connection, whose reader
//! would send its replies to whoever sent the last datagram).

use mavlink::dialects::common::MavMessage;
use mavlink::error::MessageReadError;
use mavlink::{
    MAVLinkMessageRaw, MAVLinkV2MessageRaw, MavHeader, MavlinkReader, Message, SigningConfig,
    SigningData,
};

/// Messages that command the vehicle: refused unsigned while a key is set.
pub const COMMANDING: &[u32] = &[11, 23, 76, 84];

/// One frame of a datagram, decoded.
pub struct Frame {
    pub header: MavHeader,
    pub msg: MavMessage,
    /// A valid MAVLink 2 signature under the key in force.
    pub signed: bool,
}

/// What a datagram held: its frames, and what was refused in it.
#[derive(Default)]
pub struct Decoded {
    pub frames: Vec<Frame>,
    /// Bytes that were no valid frame, or a frame the dialect cannot read.
    pub refused: usize,
    /// The first refusal's reason.
    pub why: Option<String>,
}

/// The MAVLink 2 signing key, read from its file (64 hex digits).
pub struct Key(pub [u8; 32]);

impl Key {
    pub fn parse(text: &str) -> Result<Self, String> {
        let t = text.trim();
        if t.len() != 64 || !t.bytes().all(|b| b.is_ascii_hexdigit()) {
            return Err(format!(
                "a signing key is 64 hex digits (32 bytes); the file holds {} characters",
                t.len()
            ));
        }
        let mut k = [0u8; 32];
        for (i, o) in k.iter_mut().enumerate() {
            *o = u8::from_str_radix(&t[2 * i..2 * i + 2], 16).map_err(|e| e.to_string())?;
        }
        Ok(Key(k))
    }
}

#[derive(Debug, thiserror::Error)]
pub enum KeyError {
    #[error("mavlink.key_file {path}: cannot read")]
    Read {
        path: String,
        source: std::io::Error,
    },
    #[error("mavlink.key_file {path}: mode {mode:o}, others may read it; chmod 600 it")]
    Open { path: String, mode: u32 },
    #[error("mavlink.key_file {path}: {problem}")]
    Bad { path: String, problem: String },
}

/// The signing key of `path`, a 0600 file; never printed.
pub fn read_key(path: &str) -> Result<Key, KeyError> {
    use std::os::unix::fs::PermissionsExt;
    let read = |source| KeyError::Read {
        path: path.to_string(),
        source,
    };
    let mode = std::fs::metadata(path).map_err(read)?.permissions().mode() & 0o777;
    if mode & 0o077 != 0 {
        return Err(KeyError::Open {
            path: path.to_string(),
            mode,
        });
    }
    let text = std::fs::read_to_string(path).map_err(read)?;
    Key::parse(&text).map_err(|problem| KeyError::Bad {
        path: path.to_string(),
        problem,
    })
}

/// Decodes and signs frames for one endpoint.
pub struct Wire {
    signing: Option<SigningData>,
    seq: u8,
    system_id: u8,
    component_id: u8,
}

impl Wire {
    pub fn new(key: Option<&Key>, system_id: u8, component_id: u8) -> Self {
        Self {
            signing: key.map(|k| SigningData::from_config(SigningConfig::new(k.0, 0, true, false))),
            seq: 0,
            system_id,
            component_id,
        }
    }

    pub fn signing(&self) -> bool {
        self.signing.is_some()
    }

    /// Every frame of `datagram` whose CRC holds, in order.
    pub fn decode(&self, datagram: &[u8]) -> Decoded {
        let mut d = Decoded::default();
        let mut r = MavlinkReader::new(datagram);
        loop {
            match r.read_any_raw_message::<MavMessage>() {
                Ok(raw) => self.take(raw, &mut d),
                Err(MessageReadError::Io(_)) => break,
                Err(MessageReadError::Parse(e)) => d.refuse(format!("{e}")),
            }
        }
        if d.frames.is_empty() && d.why.is_none() {
            d.refuse(format!("{} bytes with no MAVLink frame", datagram.len()));
        }
        d
    }

    fn take(&self, raw: MAVLinkMessageRaw, d: &mut Decoded) {
        let (version, signed) = match &raw {
            MAVLinkMessageRaw::V1(_) => (mavlink::MavlinkVersion::V1, false),
            MAVLinkMessageRaw::V2(m) => (
                mavlink::MavlinkVersion::V2,
                self.signing.as_ref().is_some_and(|s| s.verify_signature(m)),
            ),
        };
        match MavMessage::parse(version, raw.message_id(), raw.payload()) {
            Ok(msg) => d.frames.push(Frame {
                header: MavHeader {
                    system_id: raw.system_id(),
                    component_id: raw.component_id(),
                    sequence: raw.sequence(),
                },
                msg,
                signed,
            }),
            Err(e) => d.refuse(format!("message {}: {e}", raw.message_id())),
        }
    }

    /// `msg` as one MAVLink 2 frame of ours, signed when a key is set.
    pub fn encode(&mut self, msg: &MavMessage) -> Vec<u8> {
        let header = MavHeader {
            system_id: self.system_id as u32,
            component_id: self.component_id,
            sequence: self.seq,
        };
        self.seq = self.seq.wrapping_add(1);
        let mut raw = MAVLinkV2MessageRaw::new();
        match &self.signing {
            Some(s) => {
                raw.serialize_message_for_signing(header, msg);
                s.sign_message(&mut raw);
            }
            None => raw.serialize_message(header, msg),
        }
        raw.raw_bytes().to_vec()
    }
}

impl Decoded {
    fn refuse(&mut self, why: String) {
        self.refused += 1;
        self.why.get_or_insert(why);
    }
}
