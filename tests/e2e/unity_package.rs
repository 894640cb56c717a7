//! The Unity package as Unity would import it: every file and folder it imports (and every
//! file of its samples, which a project copies in) has a `.meta` with a fixed GUID, no two
//! GUIDs are the same, no `.meta` is left without its asset, no build output sits inside
//! the package, and the sample scene and prefab hold together: every object reference
//! resolves in its file, every script GUID is one of the package's scripts, every
//! serialized field is a public field of that script, and components and transforms point
//! back at their objects.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

fn package() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("unity-client")
}

/// Every path under `dir`, depth first, sorted.
fn walk(dir: &Path, out: &mut Vec<PathBuf>) {
    let mut entries: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.expect("entry").path())
        .collect();
    entries.sort();
    for p in entries {
        out.push(p.clone());
        if p.is_dir() {
            walk(&p, out);
        }
    }
}

/// Whether Unity imports `rel` (relative to the package): no hidden part, no part ending
/// in `~`, except a sample's contents (`Samples~/<sample>/…`, copied into a project).
fn imported(rel: &Path) -> bool {
    let parts: Vec<String> = rel.iter().map(|p| p.to_string_lossy().into_owned()).collect();
    if parts.iter().any(|p| p.starts_with('.')) {
        return false;
    }
    let tilde: Vec<usize> =
        parts.iter().enumerate().filter(|(_, p)| p.ends_with('~')).map(|(i, _)| i).collect();
    match tilde.as_slice() {
        [] => true,
        [i] => parts[*i] == "Samples~" && parts.len() > i + 1,
        _ => false,
    }
}

fn guid_of(meta: &str) -> Option<String> {
    meta.lines()
        .find_map(|l| l.strip_prefix("guid: "))
        .map(str::trim)
        .filter(|g| g.len() == 32 && g.bytes().all(|b| b.is_ascii_hexdigit()))
        .map(str::to_owned)
}

#[test]
fn every_asset_has_a_meta_with_a_unique_guid_and_no_build_output_is_inside() {
    let root = package();
    let mut all = Vec::new();
    walk(&root, &mut all);
    let mut guids: BTreeMap<String, PathBuf> = BTreeMap::new();
    let mut problems = Vec::new();
    for path in &all {
        let rel = path.strip_prefix(&root).expect("inside");
        let name = path.file_name().expect("name").to_string_lossy().into_owned();
        if name.ends_with(".meta") {
            let asset = path.with_file_name(name.trim_end_matches(".meta"));
            if imported(rel) && !asset.exists() {
                problems.push(format!("{}: a .meta without its asset", rel.display()));
            }
            continue;
        }
        for ext in [".dll", ".exe", ".pdb", ".mdb"] {
            if name.ends_with(ext) {
                problems.push(format!("{}: build output inside the package", rel.display()));
            }
        }
        if !imported(rel) {
            continue;
        }
        let meta_path = path.with_file_name(format!("{name}.meta"));
        let Ok(meta) = std::fs::read_to_string(&meta_path) else {
            problems.push(format!("{}: no .meta", rel.display()));
            continue;
        };
        let Some(guid) = guid_of(&meta) else {
            problems.push(format!("{}.meta: no 32-hex-digit guid", rel.display()));
            continue;
        };
        if path.is_dir() != meta.contains("folderAsset: yes") {
            problems.push(format!("{}.meta: folderAsset does not match", rel.display()));
        }
        if let Some(other) = guids.insert(guid.clone(), rel.to_owned()) {
            problems.push(format!(
                "{} and {}: the same guid {guid}",
                rel.display(),
                other.display()
            ));
        }
    }
    assert!(
        !root.join("build").exists(),
        "unity-client/build/ exists: build output goes to target/"
    );
    assert!(problems.is_empty(), "{}", problems.join("\n"));
    assert!(guids.len() >= 40, "{} assets", guids.len());
}

/// One YAML document of a Unity scene or prefab: its class id, file id and lines.
struct Doc {
    class: String,
    body: Vec<String>,
}

fn documents(text: &str) -> BTreeMap<i64, Doc> {
    let mut docs = BTreeMap::new();
    let mut current: Option<(i64, Doc)> = None;
    for line in text.lines() {
        if let Some(rest) = line.strip_prefix("--- !u!") {
            if let Some((id, d)) = current.take() {
                docs.insert(id, d);
            }
            let (class, id) = rest.split_once(" &").expect("--- !u!CLASS &ID");
            let id: i64 = id.trim().parse().expect("file id");
            current = Some((id, Doc { class: class.to_owned(), body: Vec::new() }));
        } else if let Some((_, d)) = current.as_mut() {
            d.body.push(line.to_owned());
        }
    }
    if let Some((id, d)) = current {
        docs.insert(id, d);
    }
    docs
}

/// The file ids `{fileID: N}` (without a guid) in `line`.
fn local_refs(line: &str) -> Vec<i64> {
    line.split("{fileID: ")
        .skip(1)
        .filter(|rest| !rest.split('}').next().unwrap_or_default().contains("guid"))
        .filter_map(|rest| rest.split(['}', ',']).next()?.trim().parse().ok())
        .filter(|id| *id != 0)
        .collect()
}

fn field(doc: &Doc, key: &str) -> Option<String> {
    doc.body.iter().find_map(|l| l.strip_prefix(&format!("  {key}: ")).map(str::to_owned))
}

fn first_ref(s: &str) -> i64 {
    local_refs(s).first().copied().unwrap_or(0)
}

/// The public fields of the MonoBehaviour in `source` (what Unity serializes).
fn public_fields(source: &str) -> BTreeSet<String> {
    source
        .lines()
        .map(str::trim)
        .filter(|l| l.starts_with("public ") && l.ends_with(';'))
        .filter_map(|l| {
            // The declaration before any initializer: no method, property or constant.
            let decl = l.split('=').next()?.trim().trim_end_matches(';');
            let plain = !decl.contains('(') && !decl.contains('{');
            let stored = [" static ", " const ", " readonly "].iter().all(|k| !decl.contains(k));
            (plain && stored).then(|| decl.split_whitespace().last().map(str::to_owned)).flatten()
        })
        .collect()
}

#[test]
fn the_sample_scene_and_prefab_hold_together() {
    let root = package();
    // Script GUIDs of the package's runtime scripts.
    let mut scripts: BTreeMap<String, String> = BTreeMap::new();
    for entry in std::fs::read_dir(root.join("Runtime/Unity")).expect("Runtime/Unity") {
        let path = entry.expect("entry").path();
        if path.extension().is_some_and(|e| e == "cs") {
            let meta = std::fs::read_to_string(path.with_extension("cs.meta")).expect("meta");
            let source = std::fs::read_to_string(&path).expect("source");
            scripts.insert(guid_of(&meta).expect("guid"), source);
        }
    }
    for sample in ["Samples~/QuestRig/QuestRig.unity", "Samples~/QuestRig/AnnotationRig.prefab"] {
        let text = std::fs::read_to_string(root.join(sample)).expect(sample);
        assert!(text.starts_with("%YAML 1.1\n%TAG !u! tag:unity3d.com,2011:\n"), "{sample}");
        let docs = documents(&text);
        let mut problems = Vec::new();
        for (id, doc) in &docs {
            for line in &doc.body {
                for r in local_refs(line) {
                    if !docs.contains_key(&r) {
                        problems.push(format!("&{id}: {line:?} points at no object"));
                    }
                }
            }
            let owner = field(doc, "m_GameObject").map(|g| first_ref(&g));
            if let Some(owner) = owner {
                // The object lists this component.
                let listed = docs.get(&owner).is_some_and(|g| {
                    g.body.iter().any(|l| l.trim() == format!("- component: {{fileID: {id}}}"))
                });
                if !listed {
                    problems.push(format!("&{id} ({}): its object does not list it", doc.class));
                }
            }
            if doc.class == "4" {
                let father = field(doc, "m_Father").map(|f| first_ref(&f)).unwrap_or(0);
                if father != 0 {
                    let child_of = docs[&father]
                        .body
                        .iter()
                        .any(|l| l.trim() == format!("- {{fileID: {id}}}"));
                    if !child_of {
                        problems.push(format!("transform &{id}: its father does not list it"));
                    }
                }
            }
            if doc.class == "114" {
                let script = field(doc, "m_Script").unwrap_or_default();
                let guid = script.split("guid: ").nth(1).and_then(|g| g.split(',').next());
                let Some(source) = guid.and_then(|g| scripts.get(g)) else {
                    problems.push(format!("&{id}: script {script} is not one of the package's"));
                    continue;
                };
                let fields = public_fields(source);
                for line in &doc.body {
                    let Some(key) = line.strip_prefix("  ").and_then(|l| l.split(':').next())
                    else {
                        continue;
                    };
                    if key.starts_with("m_") || key.starts_with(' ') || key.is_empty() {
                        continue;
                    }
                    if !fields.contains(key) {
                        problems.push(format!("&{id}: {key} is not a public field of its script"));
                    }
                }
            }
        }
        assert!(problems.is_empty(), "{sample}:\n{}", problems.join("\n"));
        let names: Vec<String> = docs.values().filter_map(|d| field(d, "m_Name")).collect();
        assert!(names.iter().any(|n| n == "vrgps Annotation Rig"), "{sample}: {names:?}");
    }
    // The scene has the XR Origin, its camera (tagged, driven by the head pose) and the rig
    // wired to them.
    let scene =
        std::fs::read_to_string(root.join("Samples~/QuestRig/QuestRig.unity")).expect("scene");
    for needle in ["m_Name: XR Origin", "m_Name: Camera Offset", "m_TagString: MainCamera"] {
        assert!(scene.contains(needle), "{needle}");
    }
    assert!(
        scene.contains("head: {fileID: 121}") && scene.contains("trackingSpace: {fileID: 111}")
    );
}
