#!/usr/bin/env bash
# Installs Fluoro's build and test dependencies from Debian 12 packages.
# Idempotent: packages already present are skipped, so a second run costs seconds.
set -euo pipefail

pkgs=(
  build-essential cmake pkg-config
  libinsighttoolkit5-dev libgdcm-tools          # CT I/O (GDCM tools: ITK's exported targets want them)
  libopenimageio-dev                            # image files
  libpng-dev                                    # PNG frames in memory (fluorod)
  libxrl-dev                                    # xraylib: attenuation data
  librandom123-dev                              # Random123: counter-based noise (Philox)
  libepoxy-dev libglm-dev libegl-dev libegl1 libegl-mesa0 libgl1-mesa-dri   # headless GL
  nlohmann-json3-dev
  libboost-dev libturbojpeg0-dev                # fluorod: Beast/Asio (header-only), JPEG frames
  libx264-dev libavcodec-dev libavutil-dev      # H.264 frames: libx264 encodes, libavcodec decodes (clients)
  libssl-dev                                    # TLS (Boost.Asio SSL)
  libgtest-dev libgmock-dev libbenchmark-dev
  python3 python3-yaml                          # docs/openapi.yaml into fluorod (GET /v1/openapi.json)
  libdcmtk-dev                                  # DCMTK: recorded runs as DICOM XA (dicom/)
  libsqlite3-dev                                # session records under --state-dir (SQLite)
  libpq-dev                                     # session records shared by nodes (--database postgresql://)
)
case "${1:-}" in
  --test)
    pkgs+=(plastimatch gnuplot-nox haproxy chromium)   # the peer, the plot, multi-node, the browser test
    pkgs+=(clang openssl curl)                         # fuzzing (libFuzzer), test certificates, the TLS check
    pkgs+=(clang-format clang-tidy)                    # the format check and clang-tidy in CI
    pkgs+=(python3-websockets python3-numpy prometheus) # the Python client's test, promtool
    pkgs+=(dicom3tools dcmtk python3-pydicom)          # DICOM runs: dciodvfy, dcmdump, a second reader
    pkgs+=(sqlite3)                                    # the records database's hostile cases
    pkgs+=(orthanc orthanc-dicomweb)                   # a PACS on loopback (--pacs, STOW-RS)
    pkgs+=(postgresql)                                 # the records shared by nodes (--database)
    pkgs+=(ffmpeg python3-av)                          # H.264 streams: ffprobe, the Python client's decoder
    pkgs+=(xz-utils)                                   # bench/gpu.sh rehearse: the GPU bundle
    command -v npm > /dev/null || pkgs+=(nodejs npm)   # playwright-core (tests/browser); keep a node already there
    ;;
  --cluster) pkgs+=(haproxy postgresql) ;;             # scripts/run-cluster.sh
esac

missing=()
for p in "${pkgs[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -eq 0 ]; then
  echo "install-deps: all ${#pkgs[@]} packages present"
  exit 0
fi
echo "install-deps: installing ${missing[*]}"
sudo_cmd=()
[ "$(id -u)" -eq 0 ] || sudo_cmd=(sudo)
export DEBIAN_FRONTEND=noninteractive
"${sudo_cmd[@]}" apt-get update -qq
"${sudo_cmd[@]}" apt-get install -y -qq --no-install-recommends "${missing[@]}"
