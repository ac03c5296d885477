//! MCAP chunk records decoded here rather than by the mcap crate, whose 0.25 reader trusts a
//! chunk's claimed uncompressed size: it reserves that much, and loops forever when the data
//! yields less (one flipped bit in a chunk header hangs the reader). Here the output is bounded
//! by the limit and by the claim, and a short or long result is an error.

use std::io::Read;

use mcap::McapError;

/// Opcode of a chunk record.
pub(crate) const CHUNK_OPCODE: u8 = 0x06;

fn take<'a>(data: &mut &'a [u8], n: usize) -> Result<&'a [u8], McapError> {
    if data.len() < n {
        return Err(McapError::UnexpectedEof);
    }
    let (head, rest) = data.split_at(n);
    *data = rest;
    Ok(head)
}

fn u32_le(data: &mut &[u8]) -> Result<u32, McapError> {
    let b = take(data, 4)?;
    Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
}

fn u64_le(data: &mut &[u8]) -> Result<u64, McapError> {
    let b = take(data, 8)?;
    Ok(u64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]))
}

/// The records of a chunk record's `body` (after opcode and length), decompressed and checked
/// against the chunk's CRC; at most `limit` bytes.
pub(crate) fn decode_chunk(mut body: &[u8], limit: usize) -> Result<Vec<u8>, McapError> {
    let data = &mut body;
    let _message_start_time = u64_le(data)?;
    let _message_end_time = u64_le(data)?;
    let uncompressed_size = u64_le(data)?;
    let uncompressed_crc = u32_le(data)?;
    let compression_len = u32_le(data)? as usize;
    let compression = String::from_utf8_lossy(take(data, compression_len)?).into_owned();
    let records_len = usize::try_from(u64_le(data)?).map_err(|_| McapError::UnexpectedEof)?;
    let records = take(data, records_len)?;
    let size = usize::try_from(uncompressed_size)
        .ok()
        .filter(|s| *s <= limit)
        .ok_or(McapError::ChunkTooLarge(uncompressed_size))?;
    let out = match compression.as_str() {
        "" => records.to_vec(),
        "zstd" => zstd::bulk::decompress(records, size).map_err(|e| McapError::DecompressionError(e.to_string()))?,
        "lz4" => {
            let mut out = Vec::new();
            let decoder = lz4::Decoder::new(records).map_err(|e| McapError::DecompressionError(e.to_string()))?;
            decoder
                .take(size as u64 + 1)
                .read_to_end(&mut out)
                .map_err(|e| McapError::DecompressionError(e.to_string()))?;
            out
        }
        other => return Err(McapError::UnsupportedCompression(other.to_string())),
    };
    if out.len() != size {
        return Err(McapError::DecompressionError(format!(
            "chunk claims {size} uncompressed bytes, its data holds {}",
            out.len()
        )));
    }
    if uncompressed_crc != 0 {
        let calculated = crc32fast::hash(&out);
        if calculated != uncompressed_crc {
            return Err(McapError::BadChunkCrc { saved: uncompressed_crc, calculated });
        }
    }
    Ok(out)
}

/// Calls `on(opcode, body)` for each record of decompressed chunk `records`.
pub(crate) fn for_each_record(
    mut records: &[u8],
    mut on: impl FnMut(u8, &[u8]) -> Result<(), McapError>,
) -> Result<(), McapError> {
    let data = &mut records;
    while !data.is_empty() {
        let opcode = take(data, 1)?[0];
        let len = usize::try_from(u64_le(data)?).map_err(|_| McapError::UnexpectedEof)?;
        on(opcode, take(data, len)?)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn chunk(compression: &str, records: &[u8], claimed: u64) -> Vec<u8> {
        let mut b = Vec::new();
        b.extend(0u64.to_le_bytes());
        b.extend(0u64.to_le_bytes());
        b.extend(claimed.to_le_bytes());
        b.extend(0u32.to_le_bytes());
        b.extend((compression.len() as u32).to_le_bytes());
        b.extend(compression.as_bytes());
        b.extend((records.len() as u64).to_le_bytes());
        b.extend(records);
        b
    }

    #[test]
    fn sizes_must_match_the_claim() {
        let inner: Vec<u8> = [0x0fu8].iter().copied().chain(4u64.to_le_bytes()).chain([0; 4]).collect();
        let z = zstd::bulk::compress(&inner, 3).unwrap();
        assert_eq!(decode_chunk(&chunk("zstd", &z, inner.len() as u64), 1 << 20).unwrap(), inner);
        assert_eq!(decode_chunk(&chunk("", &inner, inner.len() as u64), 1 << 20).unwrap(), inner);
        // claims more than the data holds: an error, not a hang
        assert!(decode_chunk(&chunk("zstd", &z, 1 << 19), 1 << 20).is_err());
        assert!(decode_chunk(&chunk("zstd", &z, 5), 1 << 20).is_err());
        assert!(matches!(decode_chunk(&chunk("zstd", &z, 1 << 40), 1 << 20), Err(McapError::ChunkTooLarge(_))));
        assert!(decode_chunk(&chunk("brotli", &z, 13), 1 << 20).is_err());
        assert!(decode_chunk(&chunk("zstd", &z, 13)[..20], 1 << 20).is_err());
        let mut seen = Vec::new();
        for_each_record(&inner, |op, body| {
            seen.push((op, body.len()));
            Ok(())
        })
        .unwrap();
        assert_eq!(seen, [(0x0f, 4)]);
        assert!(for_each_record(&inner[..10], |_, _| Ok(())).is_err());
    }
}
