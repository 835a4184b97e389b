#!/usr/bin/env bash
# Runs every windowed example with `--screenshot` under Xvfb with Mesa's software Vulkan
# (llvmpipe) and writes one PNG per example into a folder (default: target/screenshots).
#
#   scripts/screenshots.sh [OUT_DIR] [cargo profile flags, default --release]
#
# Installs xvfb and mesa-vulkan-drivers with apt-get when they are missing.
set -euo pipefail
cd "$(dirname "$0")/.."
out="${1:-target/screenshots}"
shift || true
profile=("${@:---release}")
mkdir -p "$out"

if ! command -v xvfb-run >/dev/null || ! ls /usr/share/vulkan/icd.d/lvp_icd*.json >/dev/null 2>&1; then
    echo "installing xvfb and mesa-vulkan-drivers"
    sudo_cmd=""
    if [ "$(id -u)" != 0 ]; then sudo_cmd="sudo"; fi
    $sudo_cmd apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $sudo_cmd apt-get install -y -qq xvfb mesa-vulkan-drivers >/dev/null
fi

# Software Vulkan only: no GPU is needed.
export WGPU_BACKEND=vulkan
export VK_ICD_FILENAMES
VK_ICD_FILENAMES="$(ls /usr/share/vulkan/icd.d/lvp_icd*.json | head -1)"

examples=(reach minimal animated pinned full_body "crowd --count 36" asf)
cargo build "${profile[@]}" --examples
status=0
for spec in "${examples[@]}"; do
    read -r name args <<<"$spec"
    png="$(realpath -m "$out/$name.png")"
    rm -f "$png"
    echo "== $name -> $png"
    # shellcheck disable=SC2086 # args are words on purpose
    if ! timeout 600 xvfb-run -a -s "-screen 0 1280x720x24" \
        cargo run -q "${profile[@]}" --example "$name" -- $args --screenshot "$png"; then
        echo "!! $name failed"
        status=1
    fi
    if [ ! -s "$png" ]; then
        echo "!! $name wrote no screenshot"
        status=1
    fi
done
exit $status
