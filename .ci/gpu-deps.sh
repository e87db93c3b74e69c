#!/usr/bin/env bash
# The software GPU the compositor tests run on in CI (Mesa's lavapipe
# Vulkan driver and the Vulkan loader). Runnable by hand as root.
set -euo pipefail
if ! dpkg -s mesa-vulkan-drivers libvulkan1 >/dev/null 2>&1; then
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq mesa-vulkan-drivers libvulkan1
fi
