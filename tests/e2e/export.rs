//! Export end to end: three simulated takes of three objects recorded, labelled and
//! segmented by the real server, accepted and one trimmed through the review API, then
//! `vrgps export`: read back with the Python `webdataset` package and NumPy, the
//! documented PyTorch example run on it, exported again to the same bytes (tar and folder
//! alike), and an export killed half way finished by running it again.

use crate::common;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use common::RunningServer;

fn python() -> PathBuf {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join(".venv/bin/python");
    assert!(p.exists(), "run scripts/test.sh: it creates .venv");
    p
}

fn vrgps() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_vrgps"));
    c.env("VRGPS_LOG", "warn");
    c
}

fn export(data: &Path, out: &Path, extra: &[&str]) -> String {
    let o = vrgps()
        .arg("export")
        .arg("--out")
        .arg(out)
        .arg("--data-dir")
        .arg(data)
        .args(extra)
        .output()
        .expect("vrgps export");
    assert!(o.status.success(), "export: {}", String::from_utf8_lossy(&o.stderr));
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// A data directory with three accepted takes (a lid, a door and a drawer, three objects),
/// one of them with frames 40–59 trimmed; the trimmed episode's id.
fn three_accepted_takes(dir: &Path) -> (PathBuf, String) {
    let data = dir.join("data");
    for (class, seed) in [("lid", "11"), ("door", "12"), ("drawer", "13")] {
        let size = ["--takes", "1", "--width", "424", "--height", "240"];
        common::demo(&data, &[&size[..], &["--class", class, "--seed", seed]].concat());
    }
    let o = vrgps()
        .args(["user", "add", "rob", "--role", "reviewer", "--data-dir"])
        .arg(&data)
        .output()
        .expect("user add");
    assert!(o.status.success());
    let token = String::from_utf8_lossy(&o.stdout).trim().to_owned();
    let server = RunningServer::start_on(&data);
    let (status, _, body) =
        common::request(server.http, "GET", "/api/v1/episodes?part_class=door", &token, &[], "");
    assert_eq!(status, 200);
    let page: serde_json::Value = serde_json::from_slice(&body).expect("json");
    let door = page["episodes"][0]["id"].as_str().expect("a door take").to_owned();
    let trim = r#"{"kind": "trim", "first_frame": 40, "last_frame": 59, "comment": "hand leaves"}"#;
    let (status, _, body) = common::request(
        server.http,
        "POST",
        &format!("/api/v1/episodes/{door}/ranges"),
        &token,
        &[("If-Match", "\"1\""), ("Content-Type", "application/json")],
        trim,
    );
    assert_eq!(status, 201, "{}", String::from_utf8_lossy(&body));
    let bulk = r#"{"filter": {}, "to": "accepted"}"#;
    let (status, _, body) = common::request(
        server.http,
        "POST",
        "/api/v1/episodes/review",
        &token,
        &[("Content-Type", "application/json")],
        bulk,
    );
    assert_eq!(status, 200, "{}", String::from_utf8_lossy(&body));
    let changed: serde_json::Value = serde_json::from_slice(&body).expect("json");
    assert_eq!(changed["changed"].as_array().map(Vec::len), Some(3), "{changed}");
    server.terminate();
    (data, door)
}

/// A seed that puts the three objects in three different splits (with shares of a third).
fn seed_with_three_splits() -> u64 {
    let shares = vrgps_export::SplitShares { train: 0.34, val: 0.33, test: 0.33 };
    (0..1000)
        .find(|seed| {
            let splits: std::collections::BTreeSet<_> = ["lid-0011", "door-0012", "drawer-0013"]
                .iter()
                .map(|o| vrgps_export::split::split_of(*seed, o, shares))
                .collect();
            splits.len() == 3
        })
        .expect("a seed")
}

#[test]
fn accepted_takes_export_load_in_python_and_repeat_byte_for_byte() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (data, door) = three_accepted_takes(dir.path());
    let seed = seed_with_three_splits().to_string();
    let options = ["--seed", seed.as_str(), "--split", "0.34,0.33,0.33"];

    let first = dir.path().join("first");
    let said = export(&data, &first, &options);
    assert!(said.contains("from 3 episodes") && said.contains("3 shards written"), "{said}");

    // The Python reader: shapes, dtypes, labels, catalog, splits, trims, intrinsics.
    let o = Command::new(python())
        .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/python/check_export.py"))
        .arg(&first)
        .arg(&data)
        .args([door.as_str(), "40", "59"])
        .output()
        .expect("python");
    assert!(
        o.status.success(),
        "check_export.py: {}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    let report: serde_json::Value = serde_json::from_slice(&o.stdout).expect("report");
    assert!(report["samples"].as_u64() > Some(500), "{report}");
    assert_eq!(report["splits"].as_object().map(|s| s.len()), Some(3), "{report}");

    // The PyTorch example of docs/dataset.md, as written there.
    let doc =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/dataset.md"))
            .expect("docs/dataset.md");
    let example =
        doc.split("```python\n").nth(1).and_then(|s| s.split("```").next()).expect("the example");
    assert!(example.lines().count() <= 10, "the example is ten lines:\n{example}");
    let o = Command::new(python()).arg("-c").arg(example).arg(&first).output().expect("python");
    let printed = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "the example: {printed}{}", String::from_utf8_lossy(&o.stderr));
    assert!(
        printed.contains("torch.Size([4, 3, 640, 640]) torch.Size([4, 640, 640]) torch.Size([4, 24576, 3]) torch.Size([4, 3, 3])"),
        "{printed}"
    );

    // Again: the same bytes. The folder format holds the same files as the tars.
    let second = dir.path().join("second");
    export(&data, &second, &options);
    let (a, b) = (common::files(&first), common::files(&second));
    assert_eq!(a.keys().collect::<Vec<_>>(), b.keys().collect::<Vec<_>>());
    assert!(a == b, "a second export differs");
    let folder = dir.path().join("folder");
    export(&data, &folder, &[&options[..], &["--format", "folder"]].concat());
    let in_folders: BTreeMap<String, Vec<u8>> = common::files(&folder)
        .into_iter()
        .filter(|(k, _)| k != "manifest.json")
        .map(|(k, v)| (k.rsplit('/').next().unwrap_or_default().to_owned(), v))
        .collect();
    let mut in_tars = BTreeMap::new();
    for (name, bytes) in a.iter().filter(|(k, _)| k.ends_with(".tar")) {
        let mut archive = tar::Archive::new(bytes.as_slice());
        for entry in archive.entries().expect("entries") {
            let mut entry = entry.expect("entry");
            let mut content = Vec::new();
            std::io::Read::read_to_end(&mut entry, &mut content).expect("member");
            in_tars.insert(entry.path().expect("path").display().to_string(), content);
        }
        assert!(name.ends_with(".tar"));
    }
    assert_eq!(in_folders.len(), in_tars.len());
    assert!(in_folders == in_tars, "the folder layout holds other bytes than the shards");

    // A changed option in a finished export's directory is refused.
    let o = vrgps()
        .arg("export")
        .arg("--out")
        .arg(&first)
        .arg("--data-dir")
        .arg(&data)
        .args(["--crop", "320"])
        .output()
        .expect("export");
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("holds another export"));
}

#[test]
fn an_export_killed_half_way_finishes_the_same_when_run_again() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (data, _) = three_accepted_takes(dir.path());
    // Small shards, so that some are finished when it is killed.
    let options = ["--shard-frames", "60"];
    let reference = dir.path().join("reference");
    export(&data, &reference, &options);

    let out = dir.path().join("killed");
    let mut child = vrgps()
        .arg("export")
        .arg("--out")
        .arg(&out)
        .arg("--data-dir")
        .arg(&data)
        .args(options)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("export");
    let deadline = Instant::now() + Duration::from_secs(120);
    let finished = |out: &Path| {
        std::fs::read_dir(out.join(".progress"))
            .map(|d| {
                d.filter_map(Result::ok)
                    .map(|e| e.file_name().to_string_lossy().into_owned())
                    .filter(|n| n.ends_with(".json") && n != "plan.json")
                    .count()
            })
            .unwrap_or(0)
    };
    while finished(&out) < 1 && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(20));
    }
    child.kill().expect("kill");
    child.wait().expect("wait");
    // Shards are made two at a time: at the first one recorded, the third has barely begun.
    assert!(finished(&out) >= 1, "a shard finished before the kill");
    assert!(!out.join("manifest.json").exists(), "killed before the end");

    let said = export(&data, &out, &options);
    let resumed: usize = said
        .lines()
        .next()
        .unwrap_or_default()
        .rsplit(", ")
        .next()
        .and_then(|s| s.split_whitespace().next())
        .and_then(|n| n.parse().ok())
        .expect("resumed count");
    assert!(resumed >= 1, "{said}");
    assert!(
        common::files(&out) == common::files(&reference),
        "the resumed export differs from one never stopped"
    );
    assert!(
        !std::fs::read_dir(&out).expect("dir").any(|e| e
            .expect("e")
            .file_name()
            .to_string_lossy()
            .ends_with(".part"))
    );
}

/// `vrgps export --format rerun EPISODE` (built with `--features rerun`): the episode as a
/// Rerun recording, read back with Rerun's own reader.
#[cfg(feature = "rerun")]
#[test]
fn an_episode_exports_as_a_rerun_recording() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (data, door) = three_accepted_takes(dir.path());
    let rrd = dir.path().join("door.rrd");
    let o = vrgps()
        .args(["export", "--format", "rerun", door.as_str(), "--out"])
        .arg(&rrd)
        .arg("--data-dir")
        .arg(&data)
        .output()
        .expect("export");
    let said = String::from_utf8_lossy(&o.stdout).into_owned();
    assert!(o.status.success(), "{said}{}", String::from_utf8_lossy(&o.stderr));
    // "wrote FILE (N frames, M with labels and object points)"
    let numbers: Vec<u64> = said.split(['(', ' ', ',']).filter_map(|w| w.parse().ok()).collect();
    let [frames, labelled] = numbers[..] else { panic!("{said}") };
    assert!(frames > 200 && labelled > 150, "{said}");
    let o = Command::new(python())
        .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/python/check_rrd.py"))
        .arg(&rrd)
        .args([frames.to_string(), labelled.to_string()])
        .output()
        .expect("python");
    assert!(
        o.status.success(),
        "check_rrd.py: {}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
}
