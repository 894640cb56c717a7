#!/usr/bin/env bash
# Checks the invariants ARCHITECTURE.md states as absences, from the real dependency graph.
set -euo pipefail
cd "$(dirname "$0")/.."

fail=0
forbid() { # crate, forbidden dependency, reason
  if cargo tree --locked -p "$1" -e normal --prefix none 2>/dev/null | awk '{print $1}' | grep -qx "$2"; then
    echo "architecture: $1 must not depend on $2 ($3)"
    fail=1
  fi
}
for dep in tokio zenoh axum nalgebra opencv; do
  forbid vrgps-protocol "$dep" "protocol is plain data and pure functions"
done
for dep in tokio zenoh axum opencv; do
  forbid vrgps-geometry "$dep" "geometry is pure"
done
for dep in axum prometheus-client figment; do
  forbid vrgps-transport "$dep" "transport is keys and session settings only"
done
for dep in tokio zenoh axum rusqlite; do
  forbid vrgps-credentials "$dep" "credentials writes a lab's CA and certificates to files, nothing more"
done
if grep -rnE 'std::(fs|net)|tokio' protocol/src geometry/src; then
  echo "architecture: protocol/src or geometry/src does IO"
  fail=1
fi
# In sim, only the rig edge does IO.
if grep -lE 'std::(fs|net)|tokio(_tungstenite)?::|zenoh::' sim/src/*.rs | grep -v '^sim/src/rig.rs$'; then
  echo "architecture: sim does IO outside sim/src/rig.rs"
  fail=1
fi
for dep in tokio zenoh axum opencv; do
  forbid vrgps-realsense "$dep" "realsense reads files into protocol messages, nothing more"
done
# A crate whose only way to tokio is the synchronous `postgres` client (which runs its
# own small runtime inside) and its TLS (tokio-postgres-rustls, tokio-rustls): no async
# code and no network of its own.
tokio_only_inside_postgres() { # crate, reason
  local dependents
  for dep in tokio tokio-util; do
    dependents=$(cargo tree --locked -p "$1" -e normal -i "$dep" --depth 1 --prefix none 2>/dev/null |
      awk 'NR > 1 {print $1}' | sort -u)
    for via in $dependents; do
      case "$dep:$via" in
        tokio:postgres | tokio:tokio-postgres | tokio:tokio-util | tokio-util:tokio-postgres) ;;
        tokio:tokio-postgres-rustls | tokio:tokio-rustls) ;;
        *) echo "architecture: $1 reaches $dep through $via ($2)"; fail=1 ;;
      esac
    done
  done
}
for dep in tokio zenoh axum opencv; do
  forbid vrgps-record "$dep" "record is the sans-IO pinch detector and episode state machine"
done
for dep in zenoh axum opencv; do
  forbid vrgps-storage "$dep" "storage writes files and the catalog; it knows no network"
done
tokio_only_inside_postgres vrgps-storage "storage writes files and the catalog; its one connection is the catalog's"
# OpenCV is linked by vrgps-segment alone: no other crate depends on it directly (the
# server and the binary reach it only through vrgps-segment).
for crate in vrgps-label vrgps-storage vrgps-sim vrgps-transport vrgps-record vrgps-realsense; do
  forbid "$crate" opencv "only vrgps-segment links OpenCV"
done
for crate in vrgps-server vrgps-export vrgps; do
  if cargo tree --locked -p "$crate" -e normal --depth 1 --prefix none 2>/dev/null | awk '{print $1}' | grep -qx opencv; then
    echo "architecture: $crate depends on opencv directly (only vrgps-segment links OpenCV)"
    fail=1
  fi
done
# Export reads the catalog and episode files and writes a dataset: no network, no server.
for dep in zenoh axum vrgps-server vrgps-transport vrgps-sim; do
  forbid vrgps-export "$dep" "export is files in, files out"
done
tokio_only_inside_postgres vrgps-export "export is files in, files out (and the catalog's rows)"
# The headset core is plain C#: no UnityEngine in Runtime/Core.
if grep -rn 'UnityEngine' unity-client/Runtime/Core; then
  echo "architecture: unity-client/Runtime/Core references UnityEngine"
  fail=1
fi
for dep in tokio zenoh axum rusqlite mcap vrgps-sim vrgps-storage; do
  forbid vrgps-segment "$dep" "segment is pure computation on images and poses"
done
for dep in tokio zenoh axum opencv rusqlite mcap vrgps-sim vrgps-storage; do
  forbid vrgps-label "$dep" "label is the sans-IO clock model, alignment and labeller"
done
if grep -rnE 'std::(fs|net|thread|time::(Instant|SystemTime))|tokio' label/src; then
  echo "architecture: label/src does IO or reads clocks"
  fail=1
fi
if grep -rnE 'std::(fs|net|thread|time::Instant)|tokio' record/src; then
  echo "architecture: record/src does IO or reads clocks"
  fail=1
fi
# In realsense, only the SQLite edge does IO.
if grep -lE 'std::(fs|net)|use rusqlite|rusqlite::Connection' realsense/src/*.rs | grep -v '^realsense/src/db3.rs$'; then
  echo "architecture: realsense does IO outside realsense/src/db3.rs"
  fail=1
fi
[ "$fail" = 0 ] && echo "architecture: invariants hold"
exit "$fail"
