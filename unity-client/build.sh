#!/usr/bin/env bash
# Builds the headset core (Runtime/Core: plain C# 7, no UnityEngine) with Mono's compiler,
# then its tests and the headless headset, into build/; with "test", runs the tests
# against protocol/fixtures/ (closing line: "N passed, N failed").
set -euo pipefail
cd "$(dirname "$0")"
mkdir -p build
mcs -langversion:7 -target:library -nowarn:1591 -warnaserror+ -out:build/Vrgps.Core.dll Runtime/Core/*.cs
mcs -langversion:7 -target:exe -warnaserror+ -r:build/Vrgps.Core.dll -out:build/Vrgps.Core.Tests.exe Tests/Core/*.cs
mcs -langversion:7 -target:exe -warnaserror+ -r:build/Vrgps.Core.dll -out:build/HeadlessHeadset.exe Tests/Headless/*.cs
if [ "${1:-}" = "test" ]; then
  (cd build && mono Vrgps.Core.Tests.exe ../../protocol/fixtures)
fi
