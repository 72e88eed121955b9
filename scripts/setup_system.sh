#!/usr/bin/env bash
# Installs the system packages SAPIEN 3 needs to render on the CPU (Mesa's lavapipe Vulkan driver,
# version >= 24.3). Debian 12 ships Mesa 22.3, which fails with "failed to find a rendering device",
# so there the drivers come from bookworm-backports; Debian 13 ships a recent enough Mesa.
# Idempotent: does nothing when a recent lavapipe is already installed.
set -euo pipefail

need_version="24.3"
installed_mesa() { dpkg-query -W -f='${Version}' mesa-vulkan-drivers 2>/dev/null || true; }
recent_enough() {
  local v; v=$(installed_mesa)
  [ -n "$v" ] && dpkg --compare-versions "$v" ge "$need_version"
}
have_libs() { ldconfig -p | grep -q libvulkan.so.1 && ldconfig -p | grep -q libEGL.so.1; }

if recent_enough && have_libs; then
  echo "setup-system: mesa-vulkan-drivers $(installed_mesa) already installed"
  exit 0
fi

SUDO=""
if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi
export DEBIAN_FRONTEND=noninteractive
. /etc/os-release
pkgs="mesa-vulkan-drivers libvulkan1 libegl1 libgl1 libglx-mesa0"
case "${VERSION_CODENAME:-}" in
  bookworm)
    list=/etc/apt/sources.list.d/bookworm-backports.list
    if ! grep -rqs "bookworm-backports" /etc/apt/sources.list /etc/apt/sources.list.d/; then
      echo "deb http://deb.debian.org/debian bookworm-backports main" | $SUDO tee "$list" >/dev/null
    fi
    $SUDO apt-get update -qq
    $SUDO apt-get install -y -qq -t bookworm-backports $pkgs
    ;;
  *)
    $SUDO apt-get update -qq
    $SUDO apt-get install -y -qq $pkgs
    ;;
esac

if ! recent_enough; then
  echo "setup-system: mesa-vulkan-drivers $(installed_mesa) is older than $need_version;" \
       "SAPIEN cannot render on the CPU with it" >&2
  exit 1
fi
echo "setup-system: mesa-vulkan-drivers $(installed_mesa) installed"
