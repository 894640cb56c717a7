#!/usr/bin/env python3
"""Gives every asset of the Unity package (unity-client/) that lacks one a .meta file with
a new random GUID, as Unity would on import; existing .meta files (and their GUIDs, which
scenes and prefabs reference) are never changed. Unity skips hidden names and names
ending in "~"; a sample's files (Samples~/*) are copied into a project on import, so they
carry .meta files too. tests/e2e/unity_package.rs checks the result.

usage: python3 scripts/unity-meta.py [unity-client]
"""
import sys
import uuid
from pathlib import Path

IMPORTERS = {
    ".cs": "MonoImporter:\n  externalObjects: {}\n  serializedVersion: 2\n  defaultReferences: []\n"
           "  executionOrder: 0\n  icon: {instanceID: 0}\n",
    ".asmdef": "AssemblyDefinitionImporter:\n  externalObjects: {}\n",
    ".md": "TextScriptImporter:\n  externalObjects: {}\n",
    ".txt": "TextScriptImporter:\n  externalObjects: {}\n",
    ".json": "TextScriptImporter:\n  externalObjects: {}\n",
    ".prefab": "PrefabImporter:\n  externalObjects: {}\n",
}
DEFAULT = "DefaultImporter:\n  externalObjects: {}\n"
TAIL = "  userData: \n  assetBundleName: \n  assetBundleVariant: \n"


def ignored(name):
    return name.startswith(".") or name.endswith("~") or name.endswith(".meta")


def assets(root):
    """Every file and folder Unity imports, and those of the samples."""
    for path in sorted(root.rglob("*")):
        rel = path.relative_to(root).parts
        if path.name.endswith(".meta") or any(p.startswith(".") for p in rel):
            continue
        # Inside a "~" folder only a sample's contents count (not the Samples~ folder).
        tilde = [i for i, p in enumerate(rel) if p.endswith("~")]
        if tilde and not (rel[tilde[0]] == "Samples~" and len(rel) > tilde[0] + 1
                          and len(tilde) == 1):
            continue
        yield path


def meta_text(path):
    guid = uuid.uuid4().hex
    if path.is_dir():
        body = "folderAsset: yes\n" + DEFAULT
    elif path.name == "package.json":
        body = "PackageManifestImporter:\n  externalObjects: {}\n"
    else:
        body = IMPORTERS.get(path.suffix, DEFAULT)
    return f"fileFormatVersion: 2\nguid: {guid}\n{body}{TAIL}"


def main():
    root = Path(sys.argv[1] if len(sys.argv) > 1 else "unity-client")
    made = 0
    for path in assets(root):
        meta = path.with_name(path.name + ".meta")
        if not meta.exists():
            meta.write_text(meta_text(path))
            made += 1
    print(f"{made} .meta files written")


if __name__ == "__main__":
    main()
