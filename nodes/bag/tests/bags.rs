//! Reading and writing real MCAP files: every compression, chunked or not, ordering, filters,
//! and damaged input (each case an error, never a panic).
use std::collections::BTreeMap;
use std::path::Path;

use uw_bag::*;
use uw_msgs::{Header, Image, Odometry, Time};

fn image(t: u64) -> Image {
    Image {
        header: Header { stamp: Time::from_nanos(t), frame_id: "cam".into() },
        height: 4,
        width: 4,
        encoding: "rgb8".into(),
        is_bigendian: 0,
        step: 12,
        data: (0..48).map(|i| (i as u64 + t) as u8).collect(),
    }
}

fn odom(t: u64) -> Odometry {
    let mut o = Odometry { child_frame_id: "base_link".into(), ..Default::default() };
    o.header.stamp = Time::from_nanos(t);
    o.pose.pose.position.x = t as f64 * 1e-9;
    o
}

/// Writes images and odometry with log times deliberately out of order across chunks.
fn write_sample(path: &Path, options: &WriterOptions) -> Vec<u64> {
    let mut w = BagWriter::create(path, options).unwrap();
    w.add_topic::<Image>("/camera/image_raw", TopicQos::SensorData).unwrap();
    w.add_topic::<Odometry>("/odom", TopicQos::Reliable).unwrap();
    let mut times = Vec::new();
    for k in 0..200u64 {
        // every 10th message is late by 35 ms (as a recorder sees from a slow publisher)
        let t = 1_000_000_000 + k * 10_000_000 - if k % 10 == 9 { 35_000_000 } else { 0 };
        if k % 2 == 0 {
            w.write("/camera/image_raw", t, &image(t)).unwrap();
        } else {
            w.write("/odom", t, &odom(t)).unwrap();
        }
        times.push(t);
    }
    assert!(!path.exists(), "target appears only when finished");
    w.finish().unwrap();
    times
}

fn all_options() -> Vec<WriterOptions> {
    let mut v = Vec::new();
    for compression in [BagCompression::None, BagCompression::Zstd, BagCompression::Lz4] {
        // tiny chunks so that the sample spans many chunks whose time ranges overlap
        v.push(WriterOptions { compression, chunk_size: Some(600) });
    }
    v.push(WriterOptions { compression: BagCompression::None, chunk_size: None });
    v
}

#[test]
fn round_trip_in_log_time_order_for_every_layout() {
    let dir = tempfile::tempdir().unwrap();
    for (i, opts) in all_options().iter().enumerate() {
        let path = dir.path().join(format!("b{i}.mcap"));
        let mut times = write_sample(&path, opts);
        let bag = BagReader::open(&path).unwrap();
        assert_eq!(bag.is_indexed(), opts.chunk_size.is_some(), "{opts:?}");
        let msgs: Vec<_> = bag.messages(&ReadOptions::default()).unwrap().map(|m| m.unwrap()).collect();
        assert_eq!(msgs.len(), 200);
        let got: Vec<u64> = msgs.iter().map(|m| m.log_time).collect();
        if bag.is_indexed() {
            times.sort();
            assert_eq!(got, times, "log-time order with {opts:?}");
        } else {
            assert_eq!(got, times, "file order without an index");
        }
        for m in &msgs {
            match m.channel.topic.as_str() {
                "/camera/image_raw" => assert_eq!(m.decode::<Image>().unwrap(), image(m.log_time)),
                "/odom" => {
                    assert_eq!(m.decode::<Odometry>().unwrap(), odom(m.log_time));
                    assert!(matches!(m.decode::<Image>(), Err(BagError::TypeMismatch { .. })));
                }
                t => panic!("unexpected topic {t}"),
            }
        }
        let info = bag.info().unwrap();
        assert_eq!(info.message_count, 200);
        assert_eq!(info.topics["/odom"].1, 100);
        assert_eq!(info.topics["/odom"].0.qos, Some(TopicQos::Reliable));
        assert_eq!(info.topics["/camera/image_raw"].0.type_name, "sensor_msgs/msg/Image");
        assert_eq!(info.profile, "ros2");
    }
}

#[test]
fn topic_and_time_filters() {
    let dir = tempfile::tempdir().unwrap();
    for (i, opts) in all_options().iter().enumerate() {
        let path = dir.path().join(format!("f{i}.mcap"));
        write_sample(&path, opts);
        let bag = BagReader::open(&path).unwrap();
        let odom_only = ReadOptions { topics: Some(vec!["/odom".into()]), ..Default::default() };
        let n = bag
            .messages(&odom_only)
            .unwrap()
            .map(|m| m.unwrap())
            .inspect(|m| assert_eq!(m.channel.topic, "/odom"))
            .count();
        assert_eq!(n, 100);
        let none = ReadOptions { topics: Some(vec!["/nope".into()]), ..Default::default() };
        assert_eq!(bag.messages(&none).unwrap().count(), 0);
        let (start, end) = (1_200_000_000, 1_500_000_000);
        let window = ReadOptions { start: Some(start), end: Some(end), ..Default::default() };
        let got: Vec<u64> = bag.messages(&window).unwrap().map(|m| m.unwrap().log_time).collect();
        assert!(got.iter().all(|t| (start..end).contains(t)));
        assert_eq!(got.len(), 30);
    }
}

#[test]
fn truncated_bags_yield_good_messages_then_an_error() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("full.mcap");
    write_sample(&path, &WriterOptions { compression: BagCompression::Zstd, chunk_size: Some(2000) });
    let bytes = std::fs::read(&path).unwrap();
    let cut = dir.path().join("cut.mcap");
    let mut step = bytes.len() / 97;
    step = step.max(1);
    for len in (0..bytes.len()).step_by(step).chain([bytes.len() - 1, 9, 8, 7]) {
        std::fs::write(&cut, &bytes[..len]).unwrap();
        let Ok(bag) = BagReader::open(&cut) else { continue };
        let mut good = 0;
        let mut failed = false;
        for m in bag.messages(&ReadOptions::default()).into_iter().flatten() {
            match m {
                Ok(m) => {
                    m.decode::<Image>().or_else(|_| m.decode::<Odometry>().map(|_| image(0))).unwrap();
                    good += 1;
                }
                Err(e) => {
                    let text = e.to_string();
                    assert!(text.contains("cut.mcap") && text.contains("good messages"), "{text}");
                    failed = true;
                }
            }
        }
        assert!(good <= 200);
        if len < bytes.len() - 200 {
            assert!(failed || good < 200, "cut at {len} of {} went unnoticed", bytes.len());
        }
    }
    // empty and non-MCAP files
    std::fs::write(&cut, b"").unwrap();
    assert!(matches!(BagReader::open(&cut), Err(BagError::Mcap { .. })));
    std::fs::write(&cut, b"this is not an mcap file at all").unwrap();
    assert!(BagReader::open(&cut).unwrap_err().to_string().contains("cut.mcap"));
    assert!(matches!(BagReader::open(dir.path().join("missing.mcap")), Err(BagError::Io { .. })));
}

#[test]
fn corrupted_chunks_are_errors() {
    let dir = tempfile::tempdir().unwrap();
    for compression in [BagCompression::None, BagCompression::Zstd, BagCompression::Lz4] {
        let path = dir.path().join(format!("c{compression:?}.mcap"));
        write_sample(&path, &WriterOptions { compression, chunk_size: Some(4000) });
        let mut bytes = std::fs::read(&path).unwrap();
        // flip bytes in the middle of the data section (inside some chunk)
        let mid = bytes.len() / 3;
        for b in &mut bytes[mid..mid + 8] {
            *b ^= 0x5A;
        }
        std::fs::write(&path, &bytes).unwrap();
        let bag = BagReader::open(&path).unwrap();
        let results: Vec<_> = bag.messages(&ReadOptions::default()).unwrap().collect();
        let errors = results.iter().filter(|r| r.is_err()).count();
        let decoded_ok = results
            .iter()
            .filter_map(|r| r.as_ref().ok())
            .filter(|m| m.decode::<Image>().is_ok() || m.decode::<Odometry>().is_ok())
            .count();
        assert!(errors == 1 || decoded_ok < 200, "{compression:?}: corruption unnoticed");
    }
}

#[test]
fn unknown_records_and_foreign_channels() {
    let dir = tempfile::tempdir().unwrap();
    for chunked in [false, true] {
        let path = dir.path().join(format!("u{chunked}.mcap"));
        {
            let file = std::io::BufWriter::new(std::fs::File::create(&path).unwrap());
            let mut w = mcap::WriteOptions::new().profile("ros2").use_chunks(chunked).create(file).unwrap();
            // a ROS channel, with the schema name written without /msg/ (as ROS 1 style tools do)
            let s = w
                .add_schema("sensor_msgs/Image", "ros2msg", <Image as uw_msgs::RosMessage>::definition().as_bytes())
                .unwrap();
            let c = w.add_channel(s, "/camera/image_raw", "cdr", &BTreeMap::new()).unwrap();
            // a protobuf channel we cannot decode, and a channel with a wrong message encoding
            let p = w.add_schema("foxglove.CompressedImage", "protobuf", b"\x0a\x00").unwrap();
            let pc = w.add_channel(p, "/foxglove/image", "protobuf", &BTreeMap::new()).unwrap();
            let jc = w.add_channel(s, "/json/image", "json", &BTreeMap::new()).unwrap();
            for k in 0..10u64 {
                let t = k * 1000;
                let payload = uw_msgs::encode(&image(t)).unwrap();
                w.write_to_known_channel(
                    &mcap::records::MessageHeader { channel_id: c, sequence: k as u32, log_time: t, publish_time: t },
                    &payload,
                )
                .unwrap();
                w.write_to_known_channel(
                    &mcap::records::MessageHeader { channel_id: pc, sequence: k as u32, log_time: t, publish_time: t },
                    b"\x08\x01",
                )
                .unwrap();
                w.write_to_known_channel(
                    &mcap::records::MessageHeader { channel_id: jc, sequence: k as u32, log_time: t, publish_time: t },
                    b"{}",
                )
                .unwrap();
                w.write_private_record(
                    0x90,
                    b"future record type",
                    mcap::write::PrivateRecordOptions::IncludeInChunks.into(),
                )
                .unwrap();
            }
            w.finish().unwrap();
        }
        let bag = BagReader::open(&path).unwrap();
        let mut images = 0;
        for m in bag.messages(&ReadOptions::default()).unwrap() {
            let m = m.unwrap();
            match m.channel.topic.as_str() {
                "/camera/image_raw" => {
                    assert_eq!(m.channel.type_name, "sensor_msgs/msg/Image");
                    assert_eq!(m.decode::<Image>().unwrap(), image(m.log_time));
                    images += 1;
                }
                "/foxglove/image" => assert!(matches!(m.decode::<Image>(), Err(BagError::Encoding { .. }))),
                "/json/image" => {
                    let e = m.decode::<Image>().unwrap_err();
                    assert!(e.to_string().contains("/json/image") && e.to_string().contains("json"), "{e}");
                }
                t => panic!("{t}"),
            }
        }
        assert_eq!(images, 10);
    }
}

#[test]
fn bad_payloads_name_topic_and_time() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("p.mcap");
    let mut w = BagWriter::create(&path, &WriterOptions::default()).unwrap();
    let c = w.add_topic::<Image>("/camera/image_raw", TopicQos::SensorData).unwrap();
    let mut payload = uw_msgs::encode(&image(5)).unwrap();
    payload.truncate(payload.len() - 10);
    w.write_raw(c, 5, 5, &payload).unwrap();
    assert!(w.add_topic::<Odometry>("/camera/image_raw", TopicQos::Reliable).is_err());
    assert!(w.write("/nope", 1, &odom(1)).is_err());
    w.finish().unwrap();
    let bag = BagReader::open(&path).unwrap();
    let m = bag.messages(&ReadOptions::default()).unwrap().next().unwrap().unwrap();
    let e = m.decode::<Image>().unwrap_err().to_string();
    assert!(e.contains("/camera/image_raw") && e.contains("log time 5"), "{e}");
}

#[test]
fn unfinished_writer_leaves_a_readable_part_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("rec.mcap");
    let mut w =
        BagWriter::create(&path, &WriterOptions { compression: BagCompression::Zstd, chunk_size: Some(1000) }).unwrap();
    w.add_topic::<Odometry>("/odom", TopicQos::Reliable).unwrap();
    for k in 0..100 {
        w.write("/odom", k, &odom(k)).unwrap();
    }
    w.flush().unwrap();
    for k in 100..120 {
        w.write("/odom", k, &odom(k)).unwrap();
    }
    std::mem::forget(w); // as if the process died: no summary, no footer, buffers lost
    assert!(!path.exists());
    let part = dir.path().join("rec.mcap.part");
    let bag = BagReader::open(&part).unwrap();
    assert!(!bag.is_indexed());
    let good = bag.messages(&ReadOptions::default()).unwrap().take_while(|m| m.is_ok()).count();
    assert!(good >= 100, "only {good} of the 100 flushed messages readable");
}
