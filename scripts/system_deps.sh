#!/usr/bin/env bash
# Headless rendering needs an EGL or OSMesa GL library (Mesa llvmpipe on a CPU, the NVIDIA driver on a GPU).
# Installs the Debian packages when the libraries are missing; prints what to install when it cannot.
set -u
pkgs="libegl1 libgl1-mesa-dri libegl-mesa0 libosmesa6"
have() { ldconfig -p 2>/dev/null | grep -q "$1"; }
if have libEGL.so.1 && have libOSMesa.so; then exit 0; fi
if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
  echo "installing headless GL packages: $pkgs"
  (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $pkgs) >/dev/null || {
    echo "error: apt-get install $pkgs failed" >&2; exit 1; }
elif command -v sudo >/dev/null && command -v apt-get >/dev/null; then
  sudo apt-get install -y $pkgs
else
  echo "error: no headless GL library found. Install EGL or OSMesa, e.g. on Debian/Ubuntu:" >&2
  echo "       apt-get install $pkgs" >&2
  exit 1
fi
