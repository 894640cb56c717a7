//! Codec throughput on a full 848×480 rgb8 + z16 frame, beside a plain copy of the same bytes.

use std::hint::black_box;

use bytes::Bytes;
use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use vrgps_protocol::{Message, decode, encode_into, samples};

fn codec(c: &mut Criterion) {
    let message = Message::RgbdFrame(samples::rgbd_frame(848, 480, 1));
    let mut buffer = Vec::new();
    encode_into(&message, &mut buffer).expect("encodes");
    let frame = Bytes::from(buffer.clone());

    let mut group = c.benchmark_group("codec");
    group.throughput(Throughput::Bytes(frame.len() as u64));
    group.bench_function("encode/rgbd_frame/848x480", |b| {
        let mut out = Vec::with_capacity(frame.len());
        b.iter(|| {
            out.clear();
            encode_into(black_box(&message), &mut out).expect("encodes");
            black_box(out.len())
        })
    });
    group.bench_function("decode/rgbd_frame/848x480", |b| {
        b.iter(|| black_box(decode(black_box(frame.clone())).expect("decodes")))
    });
    group.bench_function("copy/rgbd_frame/848x480", |b| {
        let mut out = Vec::with_capacity(frame.len());
        b.iter(|| {
            out.clear();
            out.extend_from_slice(black_box(&frame));
            black_box(out.len())
        })
    });
    group.finish();
}

criterion_group!(benches, codec);
criterion_main!(benches);
