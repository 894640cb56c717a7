//! The review API at scale: with 10,000 episodes in the catalog, each with the label
//! summary the real labeller wrote for a simulated lid take (`data/label-summary.json`,
//! 3.3 KB, from `vrgps relabel` of a `vrgps demo` take), a tenth of them decided with a
//! reason: a filtered page of the queue through the router (auth, SQLite, JSON) for each
//! kind of filter, the stats, 64 wrong secrets at once (the memory Argon2 takes), and a
//! frame preview (JPEG decode, the overlay drawn, JPEG encode) of an 848×480 frame.
//! Prints p50 and p99 over many requests (the targets are p99 figures, which criterion does
//! not report).

#![allow(clippy::print_stdout)]

use std::sync::Arc;
use std::time::Instant;

use axum::body::Body;
use axum::http::{Request, header};
use bytes::Bytes;
use http_body_util::BodyExt as _;
use tower::ServiceExt as _;
use vrgps_geometry::CameraModel;
use vrgps_protocol::{ColourEncoding, ColourImage, PartClass};
use vrgps_server::review::{Review, add_user, router};
use vrgps_sim::{RenderedFrame, Renderer, d435_colour, framed_scene};
use vrgps_storage::{
    Catalog, Decision, EpisodeFacts, EpisodeStats, Finished, LabelRecord, ReviewState, Role,
};

const EPISODES: usize = 10_000;

/// A real label summary, as the server stores it.
const LABEL_SUMMARY: &str = include_str!("data/label-summary.json");

/// A field of `/proc/self/status`, KiB.
fn status_kib(field: &str) -> u64 {
    std::fs::read_to_string("/proc/self/status")
        .unwrap_or_default()
        .lines()
        .find_map(|l| l.strip_prefix(field))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        .unwrap_or(0)
}

fn percentiles(mut v: Vec<f64>) -> (f64, f64) {
    v.sort_by(f64::total_cmp);
    (v[v.len() / 2], v[(v.len() * 99).div_ceil(100) - 1])
}

/// Fills `c` with the benchmark's episodes; a reviewer's token.
fn fill(c: &mut Catalog) -> String {
    let classes = ["lid", "lid-thin", "lid-book", "handle", "door", "drawer"];
    let t0 = Instant::now();
    for i in 0..EPISODES {
        let id = format!("rig-{}-{:013}-t{:03}", i % 4, 1_797_000_000_000u64 + i as u64, i % 1000);
        let facts = EpisodeFacts {
            episode_id: id.clone(),
            rig: format!("rig-{}", i % 4),
            take: (i % 1000) as u32,
            object_id: format!("obj-{}", i % 50),
            part_class: classes[i % 6].into(),
            view_index: 0,
            annotator: format!("ann-{}", i % 12),
            camera_serial: String::new(),
            headset_device: String::new(),
            started_host_ns: 1_797_000_000_000_000_000 + i as i64 * 60_000_000_000,
            calibration_id: String::new(),
        };
        let file = format!("episodes/{}/{id}.mcap", facts.rig);
        c.begin(&facts, &file).expect("begin");
        let finished = Finished {
            path: file.clone().into(),
            size_bytes: 1,
            sha256: "00".into(),
            stats: EpisodeStats { frames: 900, messages: 9000, first_ns: None, last_ns: None },
        };
        c.finish(&id, "complete", "pinch", &file, &finished, None).expect("finish");
        // A spread of scores, and a flag on one take in seven.
        let score = ((i * 7919) % 1000) as f64 / 1000.0;
        let record = LabelRecord {
            size_bytes: 1,
            sha256: "00",
            summary_json: LABEL_SUMMARY,
            labelled_ns: 1,
            qa_score: score,
            qa_flags: if i % 7 == 0 { "static,segmentation" } else { "" },
            dropped_frames: 0,
        };
        c.set_labels(&id, &record).expect("labels");
        // A tenth decided, half of those rejected with a reason.
        if i % 10 == 3 {
            let (to, reason) = if i % 20 == 3 {
                (ReviewState::Rejected, Some("hand covers the lid"))
            } else {
                (ReviewState::Accepted, None)
            };
            let d = Decision { to, expected_version: 1, user: "rob", reason, at_ns: 1 };
            c.decide(&id, &d).expect("db").expect("decide");
        }
    }
    let token = add_user(c, "rob", Role::Reviewer, "bench").expect("user");
    eprintln!("{EPISODES} episodes catalogued in {:.1} s", t0.elapsed().as_secs_f64());
    token
}

/// p50 and p99 of each listing query through the router.
fn lists(app: &axum::Router, runtime: &tokio::runtime::Runtime, token: &str, engine: &str) {
    let queries = [
        "/api/v1/episodes?limit=50",
        "/api/v1/episodes?limit=50&part_class=drawer&min_qa=0.2&max_qa=0.8",
        "/api/v1/episodes?limit=50&review=new&flag=segmentation",
        "/api/v1/episodes?limit=50&annotator=ann-3&sort=newest",
        "/api/v1/episodes?limit=50&review=rejected&text=covers",
        "/api/v1/episodes?limit=50&rig=rig-2&from_ns=1797000100000000000&to_ns=1797000400000000000",
        "/api/v1/episodes?limit=50&object=obj-7&sort=newest",
        "/api/v1/stats",
    ];
    for q in queries {
        let mut times = Vec::new();
        for k in 0..1200 {
            let req = Request::builder()
                .uri(q)
                .header(header::AUTHORIZATION, format!("Bearer {token}"))
                .body(Body::empty())
                .expect("request");
            let t = Instant::now();
            let res = runtime.block_on(app.clone().oneshot(req)).expect("response");
            assert!(res.status().is_success());
            let body = runtime.block_on(res.into_body().collect()).expect("body").to_bytes();
            let elapsed = t.elapsed().as_secs_f64() * 1e3;
            assert!(body.len() > 100, "{q}: {}", String::from_utf8_lossy(&body));
            // The first requests verify the token (Argon2) and warm the caches.
            if k >= 200 {
                times.push(elapsed);
            }
        }
        let (p50, p99) = percentiles(times);
        println!("review/list/10k_episodes/{engine} {q}: p50 {p50:.2} ms, p99 {p99:.2} ms");
    }
}

fn main() {
    let dir = tempfile::tempdir().expect("tempdir");
    let mut c = Catalog::open(&vrgps_storage::catalog_path(dir.path())).expect("catalog");
    let token = fill(&mut c);
    drop(c);
    let app = router().with_state(Arc::new(Review::open(dir.path()).expect("review")));
    let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build().expect("rt");
    lists(&app, &runtime, &token, "sqlite");
    // The same catalog on PostgreSQL (a throwaway cluster of Debian's server, on loopback).
    {
        let pg = vrgps_testkit::Postgres::start();
        let location = vrgps_storage::CatalogLocation::Postgres(vrgps_storage::PostgresCatalog {
            url: pg.url(),
            password: Some(pg.password().into()),
            connect_timeout_s: 5,
            ca: None,
        });
        let mut c = Catalog::connect(&location).expect("catalog");
        let pg_token = fill(&mut c);
        drop(c);
        let review = Review::connect(&location, dir.path()).expect("review");
        let pg_app = router().with_state(Arc::new(review));
        lists(&pg_app, &runtime, &pg_token, "postgres");
    }

    // 64 wrong secrets for a real name at once: Argon2's memory, bounded by the permits.
    // Resetting the high-water mark needs /proc/self/clear_refs (Linux); without it the
    // figure is the whole run's peak, said so.
    let reset = std::fs::write("/proc/self/clear_refs", "5").is_ok();
    let rss_before = status_kib("VmRSS:");
    eprintln!(
        "before: RSS {} MiB, high-water mark {} MiB (reset: {reset})",
        rss_before / 1024,
        status_kib("VmHWM:") / 1024
    );
    let wrong = "rob.AAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAA";
    let t = Instant::now();
    runtime.block_on(async {
        let tasks: Vec<_> = (0..64)
            .map(|_| {
                let req = Request::builder()
                    .uri("/api/v1/episodes?limit=1")
                    .header(header::AUTHORIZATION, format!("Bearer {wrong}"))
                    .body(Body::empty())
                    .expect("request");
                tokio::spawn(app.clone().oneshot(req))
            })
            .collect();
        for task in tasks {
            let res = task.await.expect("task").expect("response");
            assert_eq!(res.status(), 401);
        }
    });
    let peak_mib = status_kib("VmHWM:").saturating_sub(rss_before) as f64 / 1024.0;
    println!(
        "review/auth/64_wrong_secrets_at_once: {:.2} s, peak RSS +{peak_mib:.0} MiB",
        t.elapsed().as_secs_f64()
    );

    // A frame preview: decode an 848×480 JPEG, draw the overlay, encode.
    let renderer = Renderer::new(d435_colour(848, 480));
    let mut r = RenderedFrame::default();
    let (scene, pose) = framed_scene(PartClass::Door, 3, 0.6).expect("view");
    renderer.render(&scene, &pose, 1, &mut r);
    let mut jpeg = Vec::new();
    jpeg_encoder::Encoder::new(&mut jpeg, 90)
        .encode(&r.rgb, 848, 480, jpeg_encoder::ColorType::Rgb)
        .expect("jpeg");
    let colour = ColourImage {
        encoding: ColourEncoding::Jpeg,
        width: 848,
        height: 480,
        data: Bytes::from(jpeg),
    };
    let camera: CameraModel = d435_colour(848, 480);
    let outline: Vec<[f32; 2]> = (0..200)
        .map(|k| {
            let a = k as f32 * 0.0314;
            [424.0 + 150.0 * a.cos(), 240.0 + 120.0 * a.sin()]
        })
        .collect();
    let overlay = vrgps_segment::Overlay {
        q1: Some([-0.1, -0.1, 0.8]),
        q2: Some([-0.1, 0.15, 0.8]),
        p: Some([0.1, 0.0, 0.7]),
        outlines: vec![outline],
    };
    let mut times = Vec::new();
    for k in 0..300 {
        let t = Instant::now();
        let out = vrgps_segment::preview_jpeg(&colour, &camera, &overlay, 848).expect("preview");
        let elapsed = t.elapsed().as_secs_f64() * 1e3;
        assert!(out.len() > 1000);
        if k >= 20 {
            times.push(elapsed);
        }
    }
    let (p50, p99) = percentiles(times);
    println!("review/preview/848x480: p50 {p50:.2} ms, p99 {p99:.2} ms");
}
