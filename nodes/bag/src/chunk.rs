//! MCAP chunk records and the summary section decoded here rather than by the mcap crate, whose
//! 0.25 reader trusts a chunk's claimed uncompressed size: it reserves that much, and loops
//! forever when the data yields less (one flipped bit in a chunk header hangs the reader, and
//! its summary reader decompresses any chunk found in the summary section the same way). Here
//! the output is bounded by the limit and by the claim, and a short or long result is an error.
//! The records themselves are still parsed by `mcap::read::parse_record`.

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

/// The summary section of a bag, read record by record without decompressing anything (mcap
/// 0.25's `Summary::read` decompresses a chunk found there, with the loop described above).
/// `Ok(None)` when the bag has no summary; `Err(BadMagic)` when the end magic is missing.
pub(crate) fn read_summary(map: &[u8]) -> Result<Option<mcap::Summary>, McapError> {
    use mcap::records::Record;
    const FOOTER_RECORD: usize = 1 + 8 + 20;
    let magic = mcap::MAGIC.len();
    if map.len() < 2 * magic + FOOTER_RECORD || !map.ends_with(mcap::MAGIC) {
        return Err(McapError::BadMagic);
    }
    let footer_at = map.len() - magic - FOOTER_RECORD;
    let mut footer = &map[footer_at..map.len() - magic];
    let data = &mut footer;
    if take(data, 1)?[0] != 0x02 || u64_le(data)? != 20 {
        return Err(McapError::BadFooter);
    }
    let summary_start = usize::try_from(u64_le(data)?).map_err(|_| McapError::BadFooter)?;
    let _summary_offset_start = u64_le(data)?;
    let crc = u32_le(data)?;
    if summary_start == 0 {
        return Ok(None);
    }
    if summary_start < magic || summary_start > footer_at {
        return Err(McapError::BadFooter);
    }
    if crc != 0 {
        // from the summary section's start through the footer's fields before the CRC
        let calculated = crc32fast::hash(&map[summary_start..map.len() - magic - 4]);
        if calculated != crc {
            return Err(McapError::BadSummaryCrc { saved: crc, calculated });
        }
    }
    let mut summary = mcap::Summary::default();
    let mut channels = Vec::new();
    for_each_record(&map[summary_start..footer_at], |opcode, body| {
        // schemas, channels, indexes and statistics only: nothing here is decompressed
        if !matches!(opcode, 0x03 | 0x04 | 0x08 | 0x0A | 0x0B | 0x0D) {
            return Ok(());
        }
        match mcap::read::parse_record(opcode, body)? {
            Record::Schema { header, data } => {
                let schema = mcap::Schema {
                    id: header.id,
                    name: header.name,
                    encoding: header.encoding,
                    data: data.into_owned().into(),
                };
                summary.schemas.insert(header.id, std::sync::Arc::new(schema));
            }
            Record::Channel(c) => channels.push(c),
            Record::ChunkIndex(c) => summary.chunk_indexes.push(c),
            Record::AttachmentIndex(a) => summary.attachment_indexes.push(a),
            Record::Statistics(s) => summary.stats = Some(s),
            Record::MetadataIndex(m) => summary.metadata_indexes.push(m),
            _ => {}
        }
        Ok(())
    })?;
    for c in channels {
        let schema = match c.schema_id {
            0 => None,
            id => Some(summary.schemas.get(&id).cloned().ok_or(McapError::UnknownSchema(c.topic.clone(), id))?),
        };
        let channel = mcap::Channel {
            id: c.id,
            topic: c.topic,
            schema,
            message_encoding: c.message_encoding,
            metadata: c.metadata,
        };
        summary.channels.insert(c.id, std::sync::Arc::new(channel));
    }
    Ok(Some(summary))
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
