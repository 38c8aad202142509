#!/usr/bin/env bash
# System libraries the toolkit uses, installed with apt when missing (and when we are root / have sudo):
#  - headless GL (required): EGL or OSMesa through Mesa llvmpipe on a CPU, the NVIDIA driver on a GPU;
#  - FFmpeg shared libraries (optional): lerobot's torchcodec video decoder loads them; without them lerobot
#    falls back to PyAV after printing a long traceback on every start.
set -u
gl_pkgs="libegl1 libgl1-mesa-dri libegl-mesa0 libosmesa6"
ff_pkgs="libavcodec59 libavformat59 libavutil57 libswscale6 libswresample4 libavdevice59 libavfilter8"
have() { ldconfig -p 2>/dev/null | grep -q "$1"; }
apt_install() {  # apt_install PKGS...: quiet install, returns non-zero on failure
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    { [ -n "${_apt_updated:-}" ] || apt-get update -qq; } && _apt_updated=1 &&
      DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "$@" >/dev/null
  elif command -v sudo >/dev/null && command -v apt-get >/dev/null; then
    sudo apt-get install -y --no-install-recommends "$@"
  else
    return 1
  fi
}
if ! { have libEGL.so.1 && have libOSMesa.so; }; then
  echo "installing headless GL packages: $gl_pkgs"
  apt_install $gl_pkgs || {
    echo "error: no headless GL library found and apt could not install it. On Debian/Ubuntu:" >&2
    echo "       apt-get install $gl_pkgs" >&2
    exit 1
  }
fi
if ! have 'libavutil.so.5[6-9]\|libavutil.so.60'; then
  echo "installing FFmpeg shared libraries for torchcodec: $ff_pkgs"
  apt_install $ff_pkgs || echo "note: FFmpeg libraries not installed; lerobot will decode video with PyAV" >&2
fi
exit 0
