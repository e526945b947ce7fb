#!/usr/bin/env bash
# Installs what building and testing `wayside plot` needs beyond Rust: PNG
# text goes through font-kit, which links fontconfig and FreeType (found with
# pkg-config) and finds the DejaVu fonts at run time. Idempotent; run as
# root. Does nothing where they are present (the Debian image has them).
set -euo pipefail

need_apt=()
command -v pkg-config >/dev/null || need_apt+=(pkg-config)
pkg-config --exists fontconfig 2>/dev/null || need_apt+=(libfontconfig1-dev)
pkg-config --exists freetype2 2>/dev/null || need_apt+=(libfreetype-dev)
fc-list 2>/dev/null | grep -qi dejavu || need_apt+=(fonts-dejavu-core fontconfig)
if [ ${#need_apt[@]} -gt 0 ]; then
    if [ "$(id -u)" != 0 ]; then
        echo "build deps: missing ${need_apt[*]}; install them as root (apt-get install ${need_apt[*]})" >&2
        exit 1
    fi
    echo "build deps: installing ${need_apt[*]}"
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${need_apt[@]}" >/dev/null
fi
