//! The README's two commands set the machine up themselves: both go through
//! `scripts/prereqs.sh`, which names every system package a bare machine lacks (and
//! installs them with apt-get where it can), and `.ci/run` calls exactly the test command.

use std::path::Path;
use std::process::Command;

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

#[test]
fn the_readme_commands_are_the_scripts_and_ci_runs_the_test_command() {
    let readme = std::fs::read_to_string(root().join("README.md")).expect("README");
    let section = readme.split("## The two commands").nth(1).expect("the section");
    let section = section.split("\n## ").next().expect("section");
    let blocks: Vec<&str> =
        section.split("```sh\n").skip(1).filter_map(|b| b.split("\n```").next()).collect();
    assert_eq!(blocks, ["bash scripts/demo.sh", "bash scripts/test.sh"], "{section}");
    let ci = std::fs::read_to_string(root().join(".ci/run")).expect(".ci/run");
    let last = ci.lines().rev().find(|l| !l.trim().is_empty()).expect("a last line");
    assert_eq!(last, "bash scripts/test.sh");
    for script in ["scripts/demo.sh", "scripts/test.sh"] {
        let text = std::fs::read_to_string(root().join(script)).expect("script");
        assert!(text.contains("bash scripts/prereqs.sh"), "{script} sets the machine up");
    }
}

/// On a machine with none of the tools (a PATH holding only bash, cargo and the basic
/// utilities), the set-up names every package, in the command it would run.
#[test]
fn a_bare_machine_is_told_every_package_it_lacks() {
    let bare = tempfile::tempdir().expect("tempdir");
    let which = |tool: &str| {
        let out = Command::new("bash").args(["-c", &format!("command -v {tool}")]).output();
        String::from_utf8_lossy(&out.expect("bash").stdout).trim().to_owned()
    };
    for tool in ["bash", "cargo", "ls", "grep", "id", "cat"] {
        let path = which(tool);
        assert!(!path.is_empty(), "{tool} on this machine");
        std::os::unix::fs::symlink(&path, bare.path().join(tool)).expect("symlink");
    }
    let out = Command::new(bare.path().join("bash"))
        .arg(root().join("scripts/prereqs.sh"))
        .arg("test")
        .env_clear()
        .env("PATH", bare.path())
        .env("VRGPS_PREREQS_DRY_RUN", "1")
        .output()
        .expect("run prereqs.sh");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}{}", String::from_utf8_lossy(&out.stderr));
    let command = stdout.lines().find_map(|l| l.strip_prefix("prereqs: would run: "));
    let command = command.unwrap_or_else(|| panic!("no install command: {stdout}"));
    assert!(command.starts_with("apt-get install -y --no-install-recommends "), "{command}");
    for package in [
        "pkg-config",
        "libopencv-dev",
        "clang",
        "python3-venv",
        "libusb-1.0-0",
        "nodejs",
        "npm",
        "mono-mcs",
        "mono-devel",
        "mono-runtime",
        "iproute2",
        "tcpdump",
    ] {
        assert!(command.split(' ').any(|w| w == package), "{package} missing from: {command}");
    }
}
