#!/usr/bin/env bash
# One-time set-up on a fresh Debian machine: software Vulkan for offscreen GGUI, then the package
# (editable) with its test extras. Safe to run again.
set -euo pipefail
cd "$(dirname "$0")/.."
if command -v apt-get >/dev/null 2>&1 && [ "$(id -u)" = 0 ]; then
  if ! ls /usr/share/vulkan/icd.d/lvp_icd*.json >/dev/null 2>&1; then
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq mesa-vulkan-drivers libvulkan1 >/dev/null
  fi
else
  echo "setup: not root or no apt-get: skipping mesa-vulkan-drivers (GGUI falls back to matplotlib)" >&2
fi
python -m pip install -q -e ".[test]"
