//! What several of the protocol's test binaries share.

use kneexo_protocol::frame;

/// A frame on the wire built by hand from WIRE.md, not by the library's encoder: `payload`,
/// its CRC bound to `link`, COBS, the delimiter.
pub fn frame_of(link: u8, payload: &[u8]) -> Vec<u8> {
    let mut body = payload.to_vec();
    body.extend_from_slice(&frame::frame_check(link, payload).to_le_bytes());
    let mut out = vec![0u8; cobs::max_encoding_length(body.len())];
    let n = cobs::encode(&body, &mut out);
    out.truncate(n);
    out.push(0);
    out
}
