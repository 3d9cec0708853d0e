//! The MAVLink frame checksum, CRC-16/MCRF4XX (X.25 accumulate: reflected polynomial 0x8408,
//! initial 0xFFFF, no final xor; mavlink.io "Serialization", checksum), over header + payload
//! and then the message's CRC_EXTRA byte. Slicing-by-8: eight bytes per step through eight
//! tables, where the crate's byte-at-a-time table walk cost ~3.6 ns per byte (73 % of
//! decoding an ODOMETRY frame, docs/benchmarks.md "Latency").

/// `TABLES[k][b]`: the CRC contribution of byte `b` followed by `k` zero bytes.
static TABLES: [[u16; 256]; 8] = tables();

const fn tables() -> [[u16; 256]; 8] {
    let mut t = [[0u16; 256]; 8];
    let mut i = 0;
    while i < 256 {
        let mut c = i as u16;
        let mut bit = 0;
        while bit < 8 {
            c = if c & 1 != 0 {
                (c >> 1) ^ 0x8408
            } else {
                c >> 1
            };
            bit += 1;
        }
        t[0][i] = c;
        i += 1;
    }
    let mut k = 1;
    while k < 8 {
        let mut i = 0;
        while i < 256 {
            let prev = t[k - 1][i];
            t[k][i] = (prev >> 8) ^ t[0][(prev & 0xFF) as usize];
            i += 1;
        }
        k += 1;
    }
    t
}

/// Folds `data` into a running checksum `crc`.
pub fn accumulate(mut crc: u16, data: &[u8]) -> u16 {
    let mut chunks = data.chunks_exact(8);
    for c in &mut chunks {
        let lo = (c[0] ^ crc as u8) as usize;
        let hi = (c[1] ^ (crc >> 8) as u8) as usize;
        crc = TABLES[7][lo]
            ^ TABLES[6][hi]
            ^ TABLES[5][c[2] as usize]
            ^ TABLES[4][c[3] as usize]
            ^ TABLES[3][c[4] as usize]
            ^ TABLES[2][c[5] as usize]
            ^ TABLES[1][c[6] as usize]
            ^ TABLES[0][c[7] as usize];
    }
    for &b in chunks.remainder() {
        crc = (crc >> 8) ^ TABLES[0][((crc as u8) ^ b) as usize];
    }
    crc
}

/// The checksum of a frame: `data` is the frame from the length byte to the end of the
/// payload (the magic byte excluded), `crc_extra` the message's seed byte.
pub fn frame_crc(data: &[u8], crc_extra: u8) -> u16 {
    accumulate(accumulate(0xFFFF, data), &[crc_extra])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn check_value_of_the_catalogue() {
        // CRC-16/MCRF4XX check value (the CRC of ASCII "123456789").
        assert_eq!(accumulate(0xFFFF, b"123456789"), 0x6F91);
    }

    #[test]
    fn equals_the_crates_checksum_for_every_length_and_seed() {
        let mut x: u64 = 0x243F_6A88_85A3_08D3;
        let mut data = Vec::new();
        for len in 0..300 {
            data.clear();
            for _ in 0..len {
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                data.push(x as u8);
            }
            let extra = x as u8;
            assert_eq!(
                frame_crc(&data, extra),
                mavlink::calculate_crc(&data, extra),
                "length {len}, crc_extra {extra}"
            );
        }
    }
}
