//! CDR round trip of a 1280x720 rgb8 Image (target: ≥ 2 GB/s, memcpy class).
use divan::counter::BytesCount;
use uw_msgs::{Header, Image, Time, decode, encode};

// The nodes and the CLI use mimalloc: glibc's malloc returns the pages of a freed multi-MB
// buffer to the OS (heap trim) and faults them in again for the next frame, which costs more than
// the copy itself. The codec is measured with the allocator it runs with.
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() {
    divan::main();
}

fn hd_image() -> Image {
    let (w, h) = (1280u32, 720u32);
    Image {
        header: Header { stamp: Time { sec: 1, nanosec: 2 }, frame_id: "camera_optical_frame".into() },
        height: h,
        width: w,
        encoding: "rgb8".into(),
        is_bigendian: 0,
        step: w * 3,
        data: (0..(w * h * 3)).map(|i| (i * 31 % 251) as u8).collect(),
    }
}

#[divan::bench]
fn encode_1280x720_rgb8(bencher: divan::Bencher) {
    let img = hd_image();
    bencher.counter(BytesCount::new(img.data.len())).bench(|| encode(divan::black_box(&img)).unwrap());
}

#[divan::bench]
fn decode_1280x720_rgb8(bencher: divan::Bencher) {
    let bytes = encode(&hd_image()).unwrap();
    bencher.counter(BytesCount::new(bytes.len())).bench(|| decode::<Image>(divan::black_box(&bytes)).unwrap());
}

#[divan::bench]
fn round_trip_1280x720_rgb8(bencher: divan::Bencher) {
    let img = hd_image();
    bencher.counter(BytesCount::new(img.data.len())).bench(|| {
        let bytes = encode(divan::black_box(&img)).unwrap();
        decode::<Image>(&bytes).unwrap()
    });
}
