#!/usr/bin/env bash
# The layering the architecture promises (docs/ARCHITECTURE.md), checked on the build: nothing
# sim/ includes reaches GL, EGL, Asio or Beast, and the command line and the benchmarks do not
# link the server. Usage: layering.sh SOURCE_DIR BUILD_DIR CXX
set -euo pipefail
src="$1" build="$2" cxx="$3"
fail=0
for f in "$src"/sim/src/*.cpp; do
  bad=$("$cxx" -std=c++20 -M -I"$src/sim/include" -I"$src/renderer/include" \
        -I"$src/protocol/include" -I"$src/dicom/include" "$f" |
        tr ' ' '\n' | grep -iE 'epoxy|/EGL/|/GL/|boost/asio|boost/beast' | sort -u || true)
  if [ -n "$bad" ]; then echo "layering: $f reaches $bad"; fail=1; fi
done
for t in cli/CMakeFiles/fluoro.dir bench/CMakeFiles/fluoro-gpubench.dir; do
  if grep -q 'libfluoro_server' "$build/$t/link.txt"; then echo "layering: $t links fluoro_server"; fail=1; fi
done
[ "$fail" -eq 0 ] && echo "layering: sim/ includes no GL, EGL, Asio or Beast; cli and bench do not link the server"
exit "$fail"
