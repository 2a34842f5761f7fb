//! CRC-32 (IEEE 802.3, the checksum of zlib, gzip and PNG): reflected polynomial 0xEDB88320,
//! initial value and final xor 0xFFFFFFFF. Computed with a 16-entry table (64 bytes of flash):
//! decoding runs once per policy, so size matters more than speed.

const POLY: u32 = 0xedb8_8320;

// Evaluated at compile time: an out-of-bounds index here would be a build error, not a panic.
#[allow(clippy::indexing_slicing)]
const NIBBLE_TABLE: [u32; 16] = {
    let mut table = [0u32; 16];
    let mut i = 0;
    while i < 16 {
        let mut c = i as u32;
        let mut bit = 0;
        while bit < 4 {
            c = if c & 1 != 0 { (c >> 1) ^ POLY } else { c >> 1 };
            bit += 1;
        }
        table[i] = c;
        i += 1;
    }
    table
};

/// The CRC-32 of `bytes`.
///
/// ```
/// assert_eq!(dsp_runtime::crc32(b"123456789"), 0xcbf4_3926);
/// ```
pub fn crc32(bytes: &[u8]) -> u32 {
    let mut crc = !0u32;
    for &byte in bytes {
        crc ^= u32::from(byte);
        crc = (crc >> 4) ^ nibble(crc);
        crc = (crc >> 4) ^ nibble(crc);
    }
    !crc
}

#[inline(always)]
fn nibble(crc: u32) -> u32 {
    // The mask keeps the index below 16, so the fallback is never taken.
    NIBBLE_TABLE.get((crc & 0xf) as usize).copied().unwrap_or(0)
}
