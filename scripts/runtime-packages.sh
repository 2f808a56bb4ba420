#!/usr/bin/env bash
# The Debian packages that hold the shared libraries a binary links (ldd), plus the GL driver
# fluorod opens at run time (EGL vendors are dlopen'ed, so ldd does not see them). The
# container images' runtime stage installs exactly these. Usage: runtime-packages.sh BINARY
set -euo pipefail
bin=$1
for lib in $(ldd "$bin" | awk '/=>/ {print $3}'); do
  dpkg -S "$lib" 2> /dev/null || dpkg -S "/usr$lib" 2> /dev/null || dpkg -S "$(readlink -f "$lib")" 2> /dev/null || true
done | cut -d: -f1 | sort -u | grep -v -- '-dev$' | tr '\n' ' '
# libepoxy dlopens libGL.so.1 / libOpenGL.so.0 for the GL entry points (found by docker-check).
echo libegl1 libegl-mesa0 libgl1-mesa-dri libglvnd0 libgl1 libopengl0
