#!/usr/bin/env bash
# Installs what the rig's benchmarks and `rig doctor` use beyond the Rust toolchain:
# rt-tests (cyclictest), stress-ng, util-linux (setpriv), procps and iproute2 (`ip netns`). Debian/Ubuntu; needs root
# (or sudo). The rig itself and its tests need none of these.
set -euo pipefail
need=()
command -v cyclictest >/dev/null || need+=(rt-tests)
command -v stress-ng >/dev/null || need+=(stress-ng)
command -v setpriv >/dev/null || need+=(util-linux)
command -v pgrep >/dev/null || need+=(procps)
# The remote-host tests make network namespaces joined by a veth pair.
command -v ip >/dev/null || need+=(iproute2)
if [ ${#need[@]} -eq 0 ]; then
    echo "setup: everything is installed"
    exit 0
fi
SUDO=""
[ "$(id -u)" -eq 0 ] || SUDO="sudo"
echo "setup: installing ${need[*]}"
$SUDO apt-get update -qq
DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${need[@]}" >/dev/null
echo "setup: done"
