//! What every sample type is ([`Sample`]), the macros that make one, and
//! the checksum every consumer checks.

use crate::Header;
use iceoryx2::prelude::ZeroCopySend;

/// Every sample type: its stream, its header, and what a consumer checks.
///
/// `Pod` (no padding, every bit pattern valid) lets a sample cross a thread
/// as plain words and be borrowed straight from shared memory.
pub trait Sample:
    Copy + core::fmt::Debug + Default + ZeroCopySend + bytemuck::Pod + Send + Sync + 'static
{
    /// The stream's name, unique in a run.
    const NAME: &'static str;
    /// Bytes from the start that [`checksum`] covers: all of a control
    /// sample. A bulk sample (an image) starts with its header and covers
    /// only that: its integrity is the header and `seq`, so that a megabyte
    /// is not hashed twice a frame.
    const CHECKED_BYTES: usize = usize::MAX;
    fn header(&self) -> &Header;
    fn header_mut(&mut self) -> &mut Header;
    /// The first field a consumer reads that is not a finite number, if any.
    fn validate(&self) -> Result<(), &'static str>;
    /// What one measurement of the stream is, for a transport fault's draw:
    /// the tick, or a field the stream names (the pose's `frame`, which is
    /// sent again every tick until the next one), so that a lost measurement
    /// stays lost in every copy.
    fn link_key(&self, tick: u64) -> u64 {
        tick
    }
}

/// [`Sample::header`] and [`Sample::header_mut`] of a type whose header is
/// its `header` field.
#[macro_export]
macro_rules! header_field {
    () => {
        fn header(&self) -> &$crate::Header {
            &self.header
        }
        fn header_mut(&mut self) -> &mut $crate::Header {
            &mut self.header
        }
    };
}

/// Implements [`Sample`] for a `#[repr(C)]` type with a `header` field:
/// `sample!(Type, "stream_name", [finite fields], arrays [finite array fields])`.
#[macro_export]
macro_rules! sample {
    ($t:ty, $stream:expr, [$($f:ident),*] $(, arrays [$($a:ident),*])? $(, key $k:ident)?) => {
        impl $crate::sample::Sample for $t {
            const NAME: &'static str = $stream;
            $(fn link_key(&self, _tick: u64) -> u64 { self.$k })?
            fn header(&self) -> &$crate::Header {
                &self.header
            }
            fn header_mut(&mut self) -> &mut $crate::Header {
                &mut self.header
            }
            fn validate(&self) -> Result<(), &'static str> {
                $( if !self.$f.is_finite() { return Err(stringify!($f)); } )*
                $($( if !self.$a.iter().all(|x| x.is_finite()) { return Err(stringify!($a)); } )*)?
                Ok(())
            }
        }
    };
}

/// The checksum of a sample: an FNV-1a-style hash over its first
/// [`Sample::CHECKED_BYTES`] bytes in 64-bit words, four independent lanes so
/// that it is not one serial multiply chain, with the header's `checksum`
/// taken as zero. Read in place: a megabyte sample is never copied.
pub fn checksum<T: Sample>(s: &T) -> u64 {
    const P: u64 = 0x0100_0000_01b3;
    let bytes = bytemuck::bytes_of(s);
    let len = bytes.len().min(T::CHECKED_BYTES);
    // the word that holds the checksum, counted as zero
    let at = (s.header() as *const Header as usize - s as *const T as usize)
        + core::mem::offset_of!(Header, checksum);
    let mut h = [
        0xcbf2_9ce4_8422_2325u64,
        0x8422_2325_cbf2_9ce4,
        0x9ce4_8422_2325_cbf2,
        0x2325_cbf2_9ce4_8422,
    ];
    let word = |i: usize| {
        if i == at {
            0
        } else {
            let mut w = [0u8; 8];
            let end = (i + 8).min(len);
            w[..end - i].copy_from_slice(&bytes[i..end]);
            u64::from_le_bytes(w)
        }
    };
    let mut i = 0;
    while i + 32 <= len {
        for (l, h) in h.iter_mut().enumerate() {
            *h = (*h ^ word(i + 8 * l)).wrapping_mul(P);
        }
        i += 32;
    }
    let mut l = 0;
    while i < len {
        h[l] = (h[l] ^ word(i)).wrapping_mul(P);
        i += 8;
        l += 1;
    }
    h.iter().fold(len as u64, |acc, x| {
        (acc ^ x).wrapping_mul(P).rotate_left(29)
    })
}
