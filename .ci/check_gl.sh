#!/usr/bin/env bash
# Checks the system GL libraries that MuJoCo's headless renderers need (EGL and OSMesa);
# installs the missing ones with apt-get when root, otherwise says exactly what to install.
set -u
packages=(libegl1 libegl-mesa0 libgl1-mesa-dri libosmesa6)
if ! command -v dpkg-query >/dev/null; then
  ldconfig -p 2>/dev/null | grep -q 'libEGL.so.1\|libOSMesa' && exit 0
  echo "no EGL or OSMesa library found; install EGL (libEGL + Mesa) or OSMesa for headless rendering" >&2
  exit 2
fi
missing=()
for pkg in "${packages[@]}"; do
  dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q 'install ok installed' || missing+=("$pkg")
done
[ ${#missing[@]} -eq 0 ] && exit 0
if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
  echo "installing GL libraries: ${missing[*]}"
  (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${missing[@]}") >/dev/null 2>&1 \
    || { echo "apt-get install ${missing[*]} failed" >&2; exit 2; }
else
  echo "missing GL libraries; install them with: sudo apt-get install ${missing[*]}" >&2
  exit 2
fi
