//! A lab deployment end to end (issue 26): one PostgreSQL catalog, one S3-compatible store
//! (`s3s-fs`), three rig servers (`role = "rig"`, each with its own data folder, ports and
//! simulated rig) and one hub (`role = "hub"`). Every take appears once in the hub's
//! review API, its object has the catalog's SHA-256, the hub shows previews from the
//! store, and an export from the hub is byte-identical to an export of the same episodes
//! from a single SQLite laptop.

use crate::common;

use std::ffi::OsStr;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use common::RunningServer;
use sha2::{Digest, Sha256};
use vrgps_testkit::{ACCESS_KEY, Postgres, S3Server, SECRET_KEY};

const BUCKET: &str = "episodes";
const RIGS: [&str; 3] = ["rig-a", "rig-b", "rig-c"];
const TAKES: usize = 2;

fn hex(b: &[u8]) -> String {
    b.iter().map(|x| format!("{x:02x}")).collect()
}

/// The environment every lab process gets: the catalog's password, the store's key.
fn lab_env(pg: &Postgres) -> Vec<(String, String)> {
    vec![
        ("VRGPS_CATALOG_PASSWORD".into(), pg.password().into()),
        ("AWS_ACCESS_KEY_ID".into(), ACCESS_KEY.into()),
        ("AWS_SECRET_ACCESS_KEY".into(), SECRET_KEY.into()),
    ]
}

/// `env K=V … ` as a wrapper for [`RunningServer::start_wrapped`].
fn env_wrapper(env: &[(String, String)]) -> Vec<String> {
    std::iter::once("env".to_owned()).chain(env.iter().map(|(k, v)| format!("{k}={v}"))).collect()
}

/// A server configuration file for `role` in this lab.
fn lab_config(
    dir: &Path,
    name: &str,
    role: &str,
    pg: &Postgres,
    s3: &S3Server,
    rig: Option<&str>,
) -> PathBuf {
    lab_config_at(dir, name, role, pg, &s3.endpoint(), rig)
}

/// As [`lab_config`], the store reached at `endpoint` (a relay, say).
fn lab_config_at(
    dir: &Path,
    name: &str,
    role: &str,
    pg: &Postgres,
    endpoint: &str,
    rig: Option<&str>,
) -> PathBuf {
    let mut text = format!(
        "role = \"{role}\"\n\n[catalog]\nurl = \"{}\"\n\n[store]\nurl = \"s3://{BUCKET}/lab\"\nendpoint = \"{endpoint}\"\n",
        pg.url(),
    );
    if let Some(rig) = rig {
        text.push_str(&format!("\n[rigs.{rig}]\ntoken = \"{rig}-lab-token\"\n"));
    }
    let path = dir.join(format!("{name}.toml"));
    std::fs::write(&path, text).expect("config");
    path
}

fn start(env: &[(String, String)], dir: &Path, config: &Path) -> RunningServer {
    let data_dir = tempfile::tempdir_in(dir).expect("tempdir");
    start_in(env, data_dir, config, common::free_port())
}

/// Starts a server on `data_dir` (again, after a kill) with zenoh on `zenoh_port`.
fn start_in(
    env: &[(String, String)],
    data_dir: tempfile::TempDir,
    config: &Path,
    zenoh_port: u16,
) -> RunningServer {
    let wrapper = env_wrapper(env);
    let wrapper: Vec<&str> = wrapper.iter().map(String::as_str).collect();
    let data = data_dir.path().join("data");
    let endpoint = format!("tcp/127.0.0.1:{zenoh_port}");
    RunningServer::start_wrapped(
        &wrapper,
        data_dir,
        &data,
        ("127.0.0.1:0", &endpoint, zenoh_port),
        &[OsStr::new("--config"), config.as_os_str()],
    )
}

fn vrgps(env: &[(String, String)]) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_vrgps"));
    c.env("VRGPS_LOG", "warn").env("RUST_BACKTRACE", "0");
    for (k, v) in env {
        c.env(k, v);
    }
    c
}

/// The catalog's episodes: (id, file path, SHA-256, uploaded object key).
fn catalogued(pg: &Postgres) -> Vec<(String, String, String, Option<String>)> {
    let mut c = pg.connect().expect("connect");
    c.query("SELECT id, file_path, sha256, object_key FROM episodes ORDER BY id", &[])
        .expect("query")
        .iter()
        .map(|r| (r.get(0), r.get(1), r.get::<_, Option<String>>(2).unwrap_or_default(), r.get(3)))
        .collect()
}

fn uploaded(pg: &Postgres) -> usize {
    catalogued(pg).iter().filter(|e| e.3.is_some()).count()
}

#[test]
fn three_rigs_one_catalog_one_store_one_hub() {
    let dir = tempfile::tempdir().expect("tempdir");
    let pg = Postgres::start();
    let s3 = S3Server::start(BUCKET);
    let env = lab_env(&pg);
    let hub_config = lab_config(dir.path(), "hub", "hub", &pg, &s3, None);
    let mut rigs = Vec::new();
    for rig in RIGS {
        let config = lab_config(dir.path(), rig, "rig", &pg, &s3, Some(rig));
        rigs.push((rig, start(&env, dir.path(), &config)));
    }
    let hub = start(&env, dir.path(), &hub_config);
    let (_, health) = hub.get("/healthz");
    assert!(health.contains("\"role\":\"hub\""), "{health}");
    // A rig server does not review.
    let (status, body) = rigs[0].1.get("/api/v1/episodes");
    assert_eq!(status, 404, "{body}");
    assert!(body.contains("hub"), "{body}");

    // Each rig records its takes, at the same time.
    let sims: Vec<_> = rigs
        .iter()
        .enumerate()
        .map(|(i, (rig, server))| {
            vrgps(&[])
                .args(["simulate", "--fast", "--width", "212", "--height", "120"])
                .args(["--takes", &TAKES.to_string(), "--seed", &(31 + i).to_string()])
                .args(["--rig", rig, "--token", &format!("{rig}-lab-token")])
                .arg("--server")
                .arg(server.http.to_string())
                .arg("--zenoh-connect")
                .arg(format!("tcp/127.0.0.1:{}", server.zenoh_port))
                .spawn()
                .expect("simulate")
        })
        .collect();
    for mut sim in sims {
        assert!(sim.wait().expect("simulate").success());
    }
    // Recorded, labelled and uploaded by each rig's server.
    let want = RIGS.len() * TAKES;
    let deadline = Instant::now() + Duration::from_secs(300);
    while uploaded(&pg) < want && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(250));
    }
    let rows = catalogued(&pg);
    assert_eq!(
        uploaded(&pg),
        want,
        "{rows:?}\n{}",
        rigs.iter().map(|r| r.1.log()).collect::<String>()
    );
    for (id, file, sha, key) in &rows {
        let key = key.as_deref().expect("uploaded");
        assert_eq!(key, format!("lab/{file}"), "{id}");
        let object = std::fs::read(s3.object_file(BUCKET, key)).expect("object");
        assert_eq!(&hex(&Sha256::digest(&object)), sha, "{id}: the object has the catalog's hash");
    }
    assert_eq!(s3.objects(BUCKET).len(), want, "one object per take: {:?}", s3.objects(BUCKET));
    for (rig, server) in &rigs {
        let (_, metrics) = server.get("/metrics");
        assert_eq!(common::metric(&metrics, "vrgps_uploaded_episodes "), TAKES as f64, "{rig}");
        assert_eq!(common::metric(&metrics, "vrgps_upload_pending_episodes "), 0.0, "{rig}");
    }

    // The hub lists every take exactly once and shows its frames from the store.
    let o = vrgps(&env)
        .args(["user", "add", "rob", "--role", "reviewer", "--config"])
        .arg(&hub_config)
        .output()
        .expect("user add");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let token = String::from_utf8_lossy(&o.stdout).trim().to_owned();
    let (status, _, body) =
        common::request(hub.http, "GET", "/api/v1/episodes?limit=500", &token, &[], "");
    assert_eq!(status, 200);
    let page: serde_json::Value = serde_json::from_slice(&body).expect("json");
    let mut listed: Vec<String> = page["episodes"]
        .as_array()
        .expect("episodes")
        .iter()
        .map(|e| e["id"].as_str().expect("id").to_owned())
        .collect();
    listed.sort();
    let ids: Vec<String> = rows.iter().map(|r| r.0.clone()).collect();
    assert_eq!(listed, ids, "each take once");
    for rig in RIGS {
        assert_eq!(listed.iter().filter(|i| i.starts_with(rig)).count(), TAKES, "{rig}");
    }
    assert!(!hub.data_path().join("episodes").exists(), "the hub holds no episode file");
    let (status, kind, jpeg) = common::request(
        hub.http,
        "GET",
        &format!("/api/v1/episodes/{}/frames/10/preview.jpg", ids[0]),
        &token,
        &[],
        "",
    );
    assert_eq!((status, kind.as_str()), (200, "image/jpeg"), "{}", String::from_utf8_lossy(&jpeg));
    let accept = r#"{"filter": {}, "to": "accepted"}"#;
    let (status, _, body) = common::request(
        hub.http,
        "POST",
        "/api/v1/episodes/review",
        &token,
        &[("Content-Type", "application/json")],
        accept,
    );
    assert_eq!(status, 200, "{}", String::from_utf8_lossy(&body));

    // An export from the hub (episodes read from the store)...
    let options = ["--seed", "7", "--split", "0.34,0.33,0.33", "--crop", "96", "--points", "512"];
    let hub_data = hub.data_path();
    // `vrgps export --out OUT` on the hub, with the options above.
    let export = |out: &OsStr| {
        let mut c = vrgps(&env);
        c.arg("export").arg("--out").arg(out).arg("--config").arg(&hub_config);
        c.arg("--data-dir").arg(&hub_data).args(options);
        c
    };
    let from_hub = dir.path().join("from-hub");
    let o = export(from_hub.as_os_str()).output().expect("export");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));

    // The same export split across three workers at once (a job array on three machines)
    // into the store, then the final step that writes the manifest: the same bytes as one
    // process writes into a folder.
    let split = format!("s3://{BUCKET}/datasets/split");
    let workers: Vec<_> = (0..3)
        .map(|i| {
            export(OsStr::new(&split))
                .args(["--shard-frames", "60", "--worker", &i.to_string(), "--workers", "3"])
                .stdout(std::process::Stdio::piped())
                .stderr(std::process::Stdio::piped())
                .spawn()
                .expect("worker")
        })
        .collect();
    let workers: Vec<_> =
        workers.into_iter().map(|w| w.wait_with_output().expect("worker")).collect();
    for w in &workers {
        assert!(w.status.success(), "{}", String::from_utf8_lossy(&w.stderr));
        assert!(String::from_utf8_lossy(&w.stdout).contains("writes the manifest"));
    }
    let dataset = |s3: &S3Server| -> std::collections::BTreeMap<String, Vec<u8>> {
        s3.objects(BUCKET)
            .into_iter()
            .filter_map(|key| {
                let name = key.strip_prefix("datasets/split/")?.to_owned();
                Some((name, std::fs::read(s3.object_file(BUCKET, &key)).expect("object")))
            })
            .collect()
    };
    assert!(!dataset(&s3).contains_key("manifest.json"), "no manifest before the final step");
    let o = export(OsStr::new(&split)).args(["--shard-frames", "60"]).output().expect("final");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let said = String::from_utf8_lossy(&o.stdout);
    assert!(said.contains("0 shards written"), "the final step makes nothing: {said}");
    // A prefix holding anything but this export (the episodes' own) is refused.
    let o = export(OsStr::new(&format!("s3://{BUCKET}/lab"))).output().expect("over episodes");
    let said = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && said.contains("holds another export"), "{said}");
    let one = dir.path().join("one-process");
    let o = export(one.as_os_str()).args(["--shard-frames", "60"]).output().expect("one process");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let (a, b) = (dataset(&s3), common::files(&one));
    assert!(a.len() > 3, "several shards: {:?}", a.keys());
    assert!(a == b, "split export differs from one process: {:?} vs {:?}", a.keys(), b.keys());
    assert!(
        !hub_data.join("export-staging").read_dir().is_ok_and(|mut d| d.next().is_some()),
        "the workers' staging folders are gone"
    );

    // ... is byte for byte an export of the same episodes from one laptop's SQLite catalog.
    let laptop = dir.path().join("laptop");
    copy_to_laptop(&pg, &rigs, &laptop);
    let from_laptop = dir.path().join("from-laptop");
    let o = vrgps(&[])
        .arg("export")
        .arg("--out")
        .arg(&from_laptop)
        .arg("--data-dir")
        .arg(&laptop)
        .args(options)
        .output()
        .expect("export");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let (a, b) = (common::files(&from_hub), common::files(&from_laptop));
    assert!(a.len() > 1, "{:?}", a.keys());
    assert_eq!(a.keys().collect::<Vec<_>>(), b.keys().collect::<Vec<_>>());
    for (name, bytes) in &a {
        assert!(bytes == &b[name], "{name} differs");
    }
    for (_, server) in rigs {
        server.terminate();
    }
    hub.terminate();
}

/// A laptop's data directory holding the lab's episodes: their files (from the rigs'
/// folders) and a SQLite catalog with the same rows, made through the catalog's own
/// interface.
fn copy_to_laptop(pg: &Postgres, rigs: &[(&str, RunningServer)], laptop: &Path) {
    let location = vrgps_storage::CatalogLocation::Postgres(vrgps_storage::PostgresCatalog {
        url: pg.url(),
        password: Some(pg.password().into()),
        connect_timeout_s: 5,
        ca: None,
    });
    let lab = vrgps_storage::Catalog::connect(&location).expect("lab catalog");
    let mut copy =
        vrgps_storage::Catalog::open(&vrgps_storage::catalog_path(laptop)).expect("laptop catalog");
    let (page, _) = lab
        .list_episodes(&Default::default(), vrgps_storage::EpisodeSort::Newest, None, 1000)
        .expect("list");
    for s in page {
        let row = lab.episode(&s.id).expect("db").expect("row");
        let extras = lab.episode_extras(&s.id).expect("db").expect("extras");
        let (rig, server) = rigs.iter().find(|(r, _)| *r == row.rig).expect("its rig");
        let _ = rig;
        let from = server.data_path().join(&row.file_path);
        let to = laptop.join(&row.file_path);
        std::fs::create_dir_all(to.parent().expect("dir")).expect("mkdir");
        std::fs::copy(&from, &to).expect("copy");
        let facts = vrgps_storage::EpisodeFacts {
            episode_id: s.id.clone(),
            rig: row.rig.clone(),
            take: row.take,
            object_id: row.object_id.clone(),
            part_class: row.part_class.clone(),
            view_index: 0,
            annotator: s.annotator.clone(),
            camera_serial: String::new(),
            headset_device: String::new(),
            started_host_ns: s.started_ns,
            calibration_id: String::new(),
        };
        copy.begin(&facts, &row.file_path).expect("begin");
        let finished = vrgps_storage::Finished {
            path: to.clone(),
            size_bytes: row.size_bytes.unwrap_or(0),
            sha256: row.sha256.clone().unwrap_or_default(),
            stats: vrgps_storage::EpisodeStats {
                frames: row.frames,
                messages: row.messages,
                first_ns: None,
                last_ns: None,
            },
        };
        copy.finish(&s.id, &row.state, "pinch", &row.file_path, &finished, None).expect("finish");
        let flags = s.qa_flags.join(",");
        let labels = vrgps_storage::LabelRecord {
            size_bytes: row.size_bytes.unwrap_or(0),
            sha256: row.sha256.as_deref().unwrap_or_default(),
            summary_json: extras.label_summary.as_deref().unwrap_or("{}"),
            labelled_ns: 1,
            qa_score: s.qa_score.unwrap_or(0.0),
            qa_flags: &flags,
            dropped_frames: 0,
        };
        copy.set_labels(&s.id, &labels).expect("labels");
        let d = vrgps_storage::Decision {
            to: vrgps_storage::ReviewState::Accepted,
            expected_version: 1,
            user: "copy",
            reason: None,
            at_ns: 1,
        };
        copy.decide(&s.id, &d).expect("db").expect("accept");
    }
}

/// `vrgps simulate` of `takes` takes into `server` as `rig`.
fn simulate(server: &RunningServer, rig: &str, takes: usize, seed: usize) -> std::process::Child {
    vrgps(&[])
        .args(["simulate", "--fast", "--width", "212", "--height", "120"])
        .args(["--takes", &takes.to_string(), "--seed", &seed.to_string()])
        .args(["--rig", rig, "--token", &format!("{rig}-lab-token")])
        .arg("--server")
        .arg(server.http.to_string())
        .arg("--zenoh-connect")
        .arg(format!("tcp/127.0.0.1:{}", server.zenoh_port))
        .stdout(std::process::Stdio::null())
        .spawn()
        .expect("simulate")
}

/// One column of the catalog's episodes, by id.
fn column(pg: &Postgres, sql: &str) -> Vec<(String, Option<String>)> {
    let mut c = pg.connect().expect("connect");
    c.query(sql, &[])
        .expect("query")
        .iter()
        .map(|r| (r.get::<_, String>(0), r.get::<_, Option<String>>(1)))
        .collect()
}

fn wait_until(what: &str, within: Duration, done: impl Fn() -> bool) {
    let deadline = Instant::now() + within;
    while !done() {
        assert!(Instant::now() < deadline, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// The faults of a lab, one after another on one rig server: PostgreSQL restarted during a
/// take, the store stopped while uploads wait (recording goes on), and the server killed
/// in the middle of an upload (it resumes after the restart). Every take ends up
/// catalogued, uploaded once and verified.
#[test]
fn a_rig_rides_out_a_catalog_restart_a_store_outage_and_its_own_kill() {
    let dir = tempfile::tempdir().expect("tempdir");
    let mut pg = Postgres::start();
    let mut s3 = S3Server::start(BUCKET);
    let s3_addr: std::net::SocketAddr =
        s3.endpoint().trim_start_matches("http://").parse().expect("address");
    let relay = vrgps_testkit::Relay::start(s3_addr, 0);
    let env = lab_env(&pg);
    let endpoint = format!("http://127.0.0.1:{}", relay.port());
    let config = lab_config_at(dir.path(), "rig-a", "rig", &pg, &endpoint, Some("rig-a"));
    let zenoh_port = common::free_port();
    let server =
        start_in(&env, tempfile::tempdir_in(dir.path()).expect("dir"), &config, zenoh_port);

    // 1. PostgreSQL restarts while a take is being recorded.
    let mut sim = simulate(&server, "rig-a", 1, 41);
    wait_until("a take in recording", Duration::from_secs(60), || {
        column(&pg, "SELECT id, state FROM episodes")
            .iter()
            .any(|e| e.1.as_deref() == Some("recording"))
    });
    pg.stop();
    std::thread::sleep(Duration::from_millis(300));
    pg.resume();
    assert!(sim.wait().expect("simulate").success());
    wait_until("the take uploaded", Duration::from_secs(120), || uploaded(&pg) == 1);
    let states = column(&pg, "SELECT id, state FROM episodes");
    assert_eq!(states.len(), 1);
    assert_eq!(states[0].1.as_deref(), Some("complete"), "finished and catalogued");

    // 2. The store goes away: the next take is recorded, labelled and kept; its upload waits.
    s3.stop();
    assert!(simulate(&server, "rig-a", 1, 42).wait().expect("simulate").success());
    wait_until("the second take labelled", Duration::from_secs(120), || {
        column(
            &pg,
            "SELECT id, CAST(labelled_ns AS TEXT) FROM episodes WHERE labelled_ns IS NOT NULL",
        )
        .len()
            == 2
    });
    let text = common::wait_for_metric(
        &server,
        "vrgps_upload_failures_total",
        1.0,
        Duration::from_secs(30),
    );
    assert!(common::metric(&text, "vrgps_upload_failures_total") >= 1.0, "{text}");
    assert_eq!(uploaded(&pg), 1, "nothing uploads while the store is down");
    let local: Vec<_> = catalogued(&pg)
        .into_iter()
        .filter(|e| e.3.is_none())
        .map(|e| server.data_path().join(e.1))
        .collect();
    assert!(local.len() == 1 && local[0].is_file(), "kept locally: {local:?}");
    s3.resume();
    wait_until("the second take uploaded", Duration::from_secs(120), || uploaded(&pg) == 2);

    // 3. The server is killed while an upload is under way (a slow link to the store).
    relay.set_rate(64 << 10);
    assert!(simulate(&server, "rig-a", 1, 43).wait().expect("simulate").success());
    wait_until("an upload under way", Duration::from_secs(120), || {
        column(&pg, "SELECT id, multipart_id FROM episodes WHERE upload_state IS NULL")
            .iter()
            .any(|e| e.1.is_some())
    });
    let (data_dir, _) = server.kill();
    relay.set_rate(0);
    let server = start_in(&env, data_dir, &config, zenoh_port);
    wait_until("the third take uploaded", Duration::from_secs(120), || uploaded(&pg) == 3);
    assert!(server.log().contains("uploaded and verified"), "{}", server.log());
    for (id, _, sha, key) in catalogued(&pg) {
        let object =
            std::fs::read(s3.object_file(BUCKET, &key.expect("uploaded"))).expect("object");
        assert_eq!(hex(&Sha256::digest(&object)), sha, "{id}");
    }
    assert_eq!(s3.objects(BUCKET).len(), 3, "none lost, none twice: {:?}", s3.objects(BUCKET));
    server.terminate();
}

/// A rig server whose catalog or store cannot be used says why, once, and does not start.
#[test]
fn bad_lab_configuration_is_one_clear_error_at_start_up() {
    let dir = tempfile::tempdir().expect("tempdir");
    let pg = Postgres::start();
    let s3 = S3Server::start(BUCKET);
    let config = lab_config(dir.path(), "rig-a", "rig", &pg, &s3, Some("rig-a"));
    let serve = |env: &[(String, String)], config: &Path| {
        let out = vrgps(env)
            .args(["serve", "--http", "127.0.0.1:0", "--zenoh-listen"])
            .arg(format!("tcp/127.0.0.1:{}", common::free_port()))
            .arg("--data-dir")
            .arg(dir.path().join("data"))
            .arg("--config")
            .arg(config)
            .output()
            .expect("serve");
        assert!(!out.status.success(), "it must not start");
        String::from_utf8_lossy(&out.stderr).into_owned()
    };
    let with = |k: &str, v: &str| {
        let mut env = lab_env(&pg);
        env.retain(|(key, _)| key != k);
        env.push((k.into(), v.into()));
        env
    };
    let mut said = Vec::new();
    let e = serve(&with("VRGPS_CATALOG_PASSWORD", "wrong"), &config);
    assert!(e.contains("password authentication failed"), "{e}");
    said.push(e);
    let e = serve(&with("AWS_SECRET_ACCESS_KEY", "wrong-secret"), &config);
    assert!(e.contains("s3://episodes/lab") && e.contains("403"), "{e}");
    said.push(e);
    let away = lab_config_at(
        dir.path(),
        "away",
        "rig",
        &pg,
        &format!("http://127.0.0.1:{}", common::free_port()),
        Some("rig-a"),
    );
    let e = serve(&lab_env(&pg), &away);
    assert!(e.contains("Connection refused"), "{e}");
    said.push(e);
    let lone = dir.path().join("lone.toml");
    std::fs::write(&lone, "role = \"rig\"\n").expect("config");
    let e = serve(&lab_env(&pg), &lone);
    assert!(e.contains("[catalog] url"), "{e}");
    said.push(e);
    for e in &said {
        let errors = e.lines().filter(|l| l.starts_with("Error:") || l.contains(" ERROR ")).count();
        assert_eq!(errors, 1, "one error: {e}");
        eprintln!("{}", e.trim());
    }
}
