#!/usr/bin/env bash
# Builds the headset client with Mono's compiler into ../target/unity-client/ (outside the
# package, so Unity never sees a DLL named like one of its assemblies):
#   - the core (Runtime/Core: plain C# 7, no UnityEngine), its tests and the headless headset;
#   - the Unity layer (Runtime/Unity, then Editor) against reference declarations of the
#     Unity 6000.0, XR Hands 1.5.0 and OpenXR 1.14.0 members it uses (Tests~/Reference,
#     written from their public sources): a wrong name, a wrong signature or an ambiguous
#     name fails here as it would in Unity. Runtime/Unity is compiled without UnityEditor.
# With "test", runs the core's tests against protocol/fixtures/ (closing line: "N passed,
# N failed").
set -euo pipefail
cd "$(dirname "$0")"
out="${VRGPS_UNITY_BUILD:-../target/unity-client}"
mkdir -p "$out"
mcs -langversion:7 -target:library -nowarn:1591 -warnaserror+ -out:"$out/Vrgps.Core.dll" Runtime/Core/*.cs
mcs -langversion:7 -target:exe -warnaserror+ -r:"$out/Vrgps.Core.dll" -out:"$out/Vrgps.Core.Tests.exe" Tests/Core/*.cs
mcs -langversion:7 -target:exe -warnaserror+ -r:"$out/Vrgps.Core.dll" -out:"$out/HeadlessHeadset.exe" Tests/Headless/*.cs
# The reference assemblies: UnityEngine (with XR Hands and OpenXR) and UnityEditor.
ref=Tests~/Reference
mcs -langversion:7 -target:library -nowarn:0108,0114,0660,0661 -out:"$out/UnityEngine.Reference.dll" \
  "$ref/UnityEngine.cs" "$ref/XRHands.cs" "$ref/OpenXR.cs" "$ref/Names.UnityEngine.g.cs"
mcs -langversion:7 -target:library -r:"$out/UnityEngine.Reference.dll" -out:"$out/UnityEditor.Reference.dll" \
  "$ref/UnityEditor.cs" "$ref/Names.UnityEditor.g.cs"
# The layer as Unity compiles it (warnings stay warnings, as in Unity).
mcs -langversion:7 -target:library -r:"$out/Vrgps.Core.dll" -r:"$out/UnityEngine.Reference.dll" \
  -out:"$out/Vrgps.Unity.dll" Runtime/Unity/*.cs
mcs -langversion:7 -target:library -r:"$out/Vrgps.Core.dll" -r:"$out/UnityEngine.Reference.dll" \
  -r:"$out/UnityEditor.Reference.dll" -r:"$out/Vrgps.Unity.dll" -out:"$out/Vrgps.Editor.dll" Editor/*.cs
if [ "${1:-}" = "test" ]; then
  fixtures="$(cd ../protocol/fixtures && pwd)"
  (cd "$out" && mono Vrgps.Core.Tests.exe "$fixtures")
fi
