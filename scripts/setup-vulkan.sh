#!/usr/bin/env bash
# Installs a Vulkan driver when none is present: Mesa's lavapipe (software Vulkan, Debian
# package mesa-vulkan-drivers), which is what CI and machines without a GPU run on.
set -euo pipefail
have_icd() {
  local f
  for f in /usr/share/vulkan/icd.d/*.json /etc/vulkan/icd.d/*.json; do
    [ -e "$f" ] && return 0
  done
  return 1
}
if have_icd && { ldconfig -p 2>/dev/null || true; } | grep -q libvulkan.so.1; then
  exit 0
fi
echo "setup-vulkan: no Vulkan driver found; installing mesa-vulkan-drivers (lavapipe)" >&2
SUDO=""
if [ "$(id -u)" != 0 ]; then SUDO="sudo"; fi
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get update -qq
$SUDO apt-get install -y -qq --no-install-recommends mesa-vulkan-drivers libvulkan1 >/dev/null
have_icd || { echo "setup-vulkan: installed, but no ICD file appeared" >&2; exit 1; }
