#!/usr/bin/env bash
# Installs what the vcan rig needs: QEMU, a Debian kernel with the CAN
# modules, can-utils, busybox (for virtme-ng's guest init), mosquitto (the
# broker the daemon uplinks to) and virtme-ng in a Python virtual
# environment under /opt/vng. Idempotent; run as root.
set -euo pipefail

need_apt=()
command -v qemu-system-x86_64 >/dev/null || need_apt+=(qemu-system-x86)
command -v candump >/dev/null || need_apt+=(can-utils)
command -v busybox >/dev/null || need_apt+=(busybox-static)
command -v mosquitto >/dev/null || [ -x /usr/sbin/mosquitto ] || need_apt+=(mosquitto)
ls /boot/vmlinuz-* >/dev/null 2>&1 || need_apt+=(linux-image-amd64)
# virtme-ng goes into a virtual environment (Debian's python3 has no venv
# module without python3-venv); python3 also runs the rig's checks.
command -v python3 >/dev/null || need_apt+=(python3)
python3 -c "import ensurepip, venv" 2>/dev/null || need_apt+=(python3-venv)
if [ ${#need_apt[@]} -gt 0 ]; then
    echo "vcan rig: installing ${need_apt[*]}"
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${need_apt[@]}" >/dev/null
fi
if [ ! -x /opt/vng/bin/vng ]; then
    echo "vcan rig: installing virtme-ng into /opt/vng"
    python3 -m venv /opt/vng
    /opt/vng/bin/pip install -q virtme-ng
fi
# virtme-ng must be able to read the kernel image.
chmod 644 /boot/vmlinuz-*
