//! Server intake over zenoh on loopback, beside raw zenoh put/subscribe of the same payloads.
//!
//! `raw`: a publisher session and a subscriber session that only counts samples.
//! `server`: the same publisher into a real [`vrgps_server::Server`], whose intake decodes,
//! validates and counts each frame and hands it to the pipeline; timed until the pipeline
//! has taken every frame.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use bytes::Bytes;
use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use vrgps_protocol::{Message, MessageType, encode, samples};
use vrgps_server::metrics::{MessageLabels, Transport};
use vrgps_server::{Config, Server};
use vrgps_transport::{Source, ZenohSettings, stream_key};
use zenoh::Wait;
use zenoh::qos::CongestionControl;

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("port")
}

fn frame() -> Bytes {
    Bytes::from(encode(&Message::RgbdFrame(samples::rgbd_frame(848, 480, 1))).expect("encodes"))
}

fn wait_until(counter: impl Fn() -> u64, target: u64) {
    let deadline = Instant::now() + Duration::from_secs(120);
    while counter() < target {
        assert!(Instant::now() < deadline, "frames did not arrive");
        std::hint::spin_loop();
        std::thread::yield_now();
    }
}

fn matched(publisher: &zenoh::pubsub::Publisher<'_>) {
    let deadline = Instant::now() + Duration::from_secs(30);
    while !publisher.matching_status().wait().expect("status").matching() {
        assert!(Instant::now() < deadline, "no subscriber matched");
        std::thread::sleep(Duration::from_millis(10));
    }
}

fn raw(
    runtime: &tokio::runtime::Runtime,
    group: &mut criterion::BenchmarkGroup<'_, criterion::measurement::WallTime>,
    frame: &Bytes,
    key: &str,
    name: &str,
    contiguous: bool,
) {
    let port = free_port();
    let sub_session = runtime
        .block_on(vrgps_transport::open(&ZenohSettings::loopback(port, &[])))
        .expect("zenoh");
    let count = Arc::new(AtomicU64::new(0));
    let seen = count.clone();
    let subscriber = sub_session
        .declare_subscriber(key.to_owned())
        .callback(move |sample| {
            if contiguous {
                std::hint::black_box(sample.payload().to_bytes().len());
            } else {
                std::hint::black_box(sample.payload().len());
            }
            seen.fetch_add(1, Ordering::Relaxed);
        })
        .wait()
        .expect("subscriber");
    publish_and_count(runtime, group, name, frame, key, port, || count.load(Ordering::Relaxed));
    drop(subscriber);
    let _ = sub_session.close().wait();
}

/// Times `iters` blocking puts of `frame` from a fresh session connected to `port`, until
/// `arrived` has counted them all.
fn publish_and_count(
    runtime: &tokio::runtime::Runtime,
    group: &mut criterion::BenchmarkGroup<'_, criterion::measurement::WallTime>,
    name: &str,
    frame: &Bytes,
    key: &str,
    port: u16,
    arrived: impl Fn() -> u64,
) {
    let session = runtime
        .block_on(vrgps_transport::open(&ZenohSettings::loopback(0, &[port])))
        .expect("zenoh");
    let publisher = session
        .declare_publisher(key.to_owned())
        .congestion_control(CongestionControl::Block)
        .wait()
        .expect("publisher");
    matched(&publisher);
    group.bench_function(name, |b| {
        b.iter_custom(|iters| {
            let start_count = arrived();
            let start = Instant::now();
            for _ in 0..iters {
                publisher.put(frame.clone()).wait().expect("put");
            }
            wait_until(&arrived, start_count + iters);
            start.elapsed()
        })
    });
    drop(publisher);
    let _ = session.close().wait();
}

fn ingest(c: &mut Criterion) {
    let runtime = tokio::runtime::Runtime::new().expect("runtime");
    let frame = frame();
    let key = stream_key("rig-1", Source::Camera, MessageType::RgbdFrame);
    let mut group = c.benchmark_group("ingest");
    group.throughput(Throughput::Bytes(frame.len() as u64));
    group.sample_size(20).measurement_time(Duration::from_secs(8));

    // Raw zenoh: a subscriber that only counts, and one that also makes each payload
    // contiguous (zenoh hands a 2 MB frame over in about 40 fragments), as intake must.
    raw(&runtime, &mut group, &frame, &key, "raw_zenoh/rgbd_frame/848x480", false);
    raw(&runtime, &mut group, &frame, &key, "raw_zenoh_contiguous/rgbd_frame/848x480", true);

    // The server's intake.
    {
        let port = free_port();
        let mut config = Config::defaults().expect("defaults");
        let data = tempfile::tempdir().expect("tempdir");
        config.data_dir = data.path().to_owned();
        config.http.listen = "127.0.0.1:0".parse().expect("addr");
        config.zenoh = ZenohSettings::loopback(port, &[]);
        let server = runtime.block_on(Server::bind(config)).expect("server binds");
        let metrics = server.state().ingest.metrics().clone();
        let stop = Arc::new(tokio::sync::Notify::new());
        let stopped = stop.clone();
        let running = runtime.spawn(server.run(async move { stopped.notified().await }));
        let labels = MessageLabels {
            rig: "rig-1".into(),
            kind: "rgbd_frame".into(),
            transport: Transport::Zenoh,
        };
        let delivered = move || metrics.delivered.get_or_create(&labels).get();
        publish_and_count(
            &runtime,
            &mut group,
            "server_zenoh/rgbd_frame/848x480",
            &frame,
            &key,
            port,
            delivered,
        );
        stop.notify_one();
        runtime.block_on(running).expect("joins").expect("server stops cleanly");
    }
    group.finish();
}

criterion_group!(benches, ingest);
criterion_main!(benches);
